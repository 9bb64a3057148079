"""The API's request bodies and its error body, as pydantic models (the OpenAPI schema is made from them).

Bodies are strict (`extra="forbid"`, no type coercion: `true` is not a number, `"3"` is not an id); the
ranges of the values are checked once, by the typed commands the routes build (`app.control.commands`,
which use the cell file's ranges, `core.config.ranges`), and come back as 422 with the field named.

Thread: any (immutable models).
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, model_validator


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class ErrorBody(BaseModel):
    """Every 4xx and 5xx answer: one line that names what is wrong."""

    detail: str


class LoginBody(_Strict):
    name: str = Field(min_length=1, max_length=100)
    password: str = Field(max_length=1000)


class WeightsBody(_Strict):
    """Eq. 2's weights `{"w_theta", "w_d", "w_g"}`, normalised by the server (each in [0, 1000]; negative,
    non-finite, too large or all zero: 422). The former names `{"angle", "distance", "count"}` are still
    accepted, with a deprecation notice in the reply."""

    w_theta: float | None = Field(default=None, allow_inf_nan=False)
    w_d: float | None = Field(default=None, allow_inf_nan=False)
    w_g: float | None = Field(default=None, allow_inf_nan=False)
    angle: float | None = Field(default=None, allow_inf_nan=False, json_schema_extra={"deprecated": True})
    distance: float | None = Field(default=None, allow_inf_nan=False, json_schema_extra={"deprecated": True})
    count: float | None = Field(default=None, allow_inf_nan=False, json_schema_extra={"deprecated": True})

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


class GraspBody(_Strict):
    """Suction parameters of Alg. 2 (omitted ones stay)."""

    cup_radius_m: float | None = Field(default=None, allow_inf_nan=False)
    phi_deg: float | None = Field(default=None, allow_inf_nan=False)
    delta_deg: float | None = Field(default=None, allow_inf_nan=False)
    psi: int | None = None


class TargetBody(_Strict):
    object_id: int | None
    """An object id of the latest frame, or null for the automatic target (Alg. 1)."""


class CategoryBody(_Strict):
    name: str = Field(min_length=1, max_length=60)
    prompts: list[str] = Field(default_factory=list)
    place: list[float] = Field(default_factory=lambda: [0.0, -0.45, 0.15], min_length=3, max_length=3)
    """Where its objects are released, [x, y, z] in the world frame, metres."""


class VocabularyBody(_Strict):
    categories: list[CategoryBody] = Field(min_length=1)
    renames: dict[str, str] | None = None
    """Old name -> new name: taught examples follow a renamed category."""


class ModeBody(_Strict):
    mode: str


class ReplayBody(_Strict):
    name: str


class StepBody(_Strict):
    n: int = 1
