"""The API's request bodies and its error body, as pydantic models (the OpenAPI schema is made from them).

Bodies are strict (`extra="forbid"`, no type coercion: `true` is not a number, `"3"` is not an id). The
ranges and limits of the values are checked once, by the typed commands the routes build
(`app.control.commands`, which use the cell file's ranges, `core.config.ranges`), and come back as 422
with the field named; the schema documents the same limits (`documented`, from the same constants), so a
client can read what will be accepted. Two rules JSON Schema cannot say are only in the text: category
names must be unique, and the weights must not all be zero.

Thread: any (immutable models).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, Strict, model_validator

from app.control import commands as cmds
from core.config.ranges import RANGES


def documented(key: str) -> dict[str, Any]:
    """JSON Schema bounds of a number from its range in `core.config.ranges` (documentation only: the
    command checks them)."""
    r = RANGES[key]
    return {
        "exclusiveMinimum" if r.lo_open else "minimum": r.lo,
        "exclusiveMaximum" if r.hi_open else "maximum": r.hi,
    }


def _not_bool_or_text(v: Any) -> Any:
    if isinstance(v, (bool, str)):
        raise ValueError("must be a whole number")
    return v


Whole = Annotated[int, Strict(False), BeforeValidator(_not_bool_or_text)]
"""An integer as JSON Schema has it (3 and 3.0, not 3.5, true or "3")."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class ErrorBody(BaseModel):
    """Every 4xx and 5xx answer: one line that names what is wrong."""

    detail: str


class LoginBody(_Strict):
    name: str = Field(min_length=1, max_length=100)
    password: str = Field(max_length=1000)


NEW_NAMES, OLD_NAMES = ("w_theta", "w_d", "w_g"), ("angle", "distance", "count")


def _weights_schema(schema: dict[str, Any]) -> None:
    """One set of the three names, not both, not all zero."""

    def one_set(names: tuple[str, ...], others: tuple[str, ...]) -> dict[str, Any]:
        all_zero = {"properties": {n: {"const": 0} for n in names}, "required": list(names)}
        return {
            "required": list(names),
            "properties": {n: {"type": "number"} for n in names},
            "not": {"anyOf": [{"required": [o]} for o in others] + [all_zero]},
        }

    schema["oneOf"] = [one_set(NEW_NAMES, OLD_NAMES), one_set(OLD_NAMES, NEW_NAMES)]


def _weight(deprecated: bool = False) -> Any:
    extra: dict[str, Any] = {**documented("grasp.w_theta")}
    if deprecated:
        extra["deprecated"] = True
    return Field(default=None, allow_inf_nan=False, json_schema_extra=extra)


class WeightsBody(_Strict):
    """Eq. 2's weights `{"w_theta", "w_d", "w_g"}`, normalised by the server (each in [0, 1000], not all
    zero: else 422). The former names `{"angle", "distance", "count"}` are still accepted, with a
    deprecation notice in the reply."""

    model_config = ConfigDict(extra="forbid", strict=True, json_schema_extra=_weights_schema)

    w_theta: float | None = _weight()
    w_d: float | None = _weight()
    w_g: float | None = _weight()
    angle: float | None = _weight(deprecated=True)
    distance: float | None = _weight(deprecated=True)
    count: float | None = _weight(deprecated=True)

    @model_validator(mode="after")
    def _one_set_of_names(self) -> WeightsBody:
        new = (self.w_theta, self.w_d, self.w_g)
        old = (self.angle, self.distance, self.count)
        if all(v is not None for v in new) and all(v is None for v in old):
            return self
        if all(v is not None for v in old) and all(v is None for v in new):
            return self
        raise ValueError("give the three weights w_theta, w_d and w_g")

    @property
    def deprecated_names(self) -> bool:
        return self.w_theta is None

    def values(self) -> tuple[float, float, float]:
        w = (
            (self.angle, self.distance, self.count)
            if self.deprecated_names
            else (self.w_theta, self.w_d, self.w_g)
        )
        return w  # type: ignore[return-value]


def _grasp(key: str) -> Any:
    return Field(default=None, allow_inf_nan=False, json_schema_extra=documented(key))


class GraspBody(_Strict):
    """Suction parameters of Alg. 2 (omitted ones stay)."""

    cup_radius_m: float | None = _grasp("grasp.cup_radius_m")
    phi_deg: float | None = _grasp("grasp.phi_deg")
    delta_deg: float | None = _grasp("grasp.delta_deg")
    psi: Whole | None = Field(default=None, json_schema_extra=documented("grasp.psi"))


class TargetBody(_Strict):
    object_id: Whole | None = Field(json_schema_extra={"minimum": 1, "maximum": cmds.MAX_OBJECT_ID})
    """An object id of the latest frame, or null for the automatic target (Alg. 1)."""


class CategoryBody(_Strict):
    name: str = Field(
        max_length=cmds.MAX_CATEGORY_NAME,
        json_schema_extra={"pattern": r"\S", "not": {"pattern": r"^\s*unknown\s*$"}},
    )
    """Not empty and not `unknown` (the label of unclassified objects)."""
    prompts: list[str] = Field(
        default_factory=list,
        json_schema_extra={
            "maxItems": cmds.MAX_PROMPTS,
            "items": {"type": "string", "maxLength": cmds.MAX_PROMPT_CHARS},
        },
    )
    place: list[float] = Field(
        default_factory=lambda: [0.0, -0.45, 0.15],
        min_length=3,
        max_length=3,
        json_schema_extra={"items": {"type": "number", **documented("vocabulary.categories.place")}},
    )
    """Where its objects are released, [x, y, z] in the world frame, metres."""


class VocabularyBody(_Strict):
    categories: list[CategoryBody] = Field(min_length=1, json_schema_extra={"maxItems": cmds.MAX_CATEGORIES})
    """The whole vocabulary; names must be unique."""
    renames: dict[str, str] | None = None
    """Old name -> new name: taught examples follow a renamed category."""


class ModeBody(_Strict):
    mode: Literal["manual", "automatic", "exception"]


class ReplayBody(_Strict):
    name: str = Field(json_schema_extra={"pattern": cmds.NAME_RE.pattern})
    """A recording's name (`GET /api/recordings`)."""


class StepBody(_Strict):
    n: Whole = Field(default=1, json_schema_extra={"minimum": -cmds.MAX_STEP, "maximum": cmds.MAX_STEP})


Coordinate = Annotated[float, Field(ge=-10.0, le=10.0)]
"""A world coordinate, metres."""


class CalibrationStartBody(_Strict):
    approve_all: bool = False
    """Approve every move of the run as it is offered (each is still checked twice by the executor)."""
    taught: bool = False
    """Visit the poses recorded with `/api/calibration/poses/record` instead of generated ones."""


class ApproveMoveBody(_Strict):
    rest: bool = False
    """Approve the later moves of the run as well."""


class HoverBody(_Strict):
    point: list[Coordinate] = Field(min_length=3, max_length=3)
    """A point of the cloud, [x, y, z] metres in the world: the TCP is brought 10 mm above it."""


class WorldBody(_Strict):
    c1: list[Coordinate] = Field(min_length=3, max_length=3)
    """The bin floor's (-x, -y) corner as the cloud shows it, [x, y, z] metres in the world."""
    c2: list[Coordinate] = Field(min_length=3, max_length=3)
    """The diagonally opposite (+x, +y) corner."""
    length_m: float = Field(ge=0.05, le=3.0)
    """The floor's inner length along the world's x, metres."""
    width_m: float = Field(ge=0.05, le=3.0)
    """The floor's inner width along the world's y, metres."""
