"""Every action that changes the cell, as a typed command with the role it needs, in one place.

A command is a frozen dataclass. Constructing one checks its arguments (types and ranges; `Invalid`, a
`ValueError` carrying HTTP status 422 and a message naming the field), so a GUI callback, a REST route and
a test all build the same object, and a bad value never reaches the controller thread.
`Controller.submit(command, who)` checks the command's `ROLE` against the caller's role in the caller's
thread (403), then hands the command to the controller thread, which dispatches on its class
(`Controller._dispatch`: one `match`, from which every handler can be followed).

`COMMANDS` maps each command's `NAME` (the `what` of the audit log and of `/api/events`) to its class.
"""

from __future__ import annotations

import math
import re
from dataclasses import asdict, dataclass, fields
from typing import Any, ClassVar, Literal

from app.auth import Role
from core.config import Category
from core.config.ranges import RANGES
from pipeline.result import Weights

Mode = Literal["manual", "automatic", "exception"]
MODES: tuple[Mode, ...] = ("manual", "automatic", "exception")
NAME_RE = re.compile(r"^[A-Za-z0-9_.-]{1,40}$")
"""Names of profiles and recordings: 1-40 letters, digits, '-', '_' or '.'."""
PLAN_ID_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
MAX_CATEGORIES = 200
MAX_CATEGORY_NAME, MAX_PROMPTS, MAX_PROMPT_CHARS = 60, 20, 200
MAX_OBJECT_ID = 65535
MAX_STEP = 100_000
"""Limits of the commands' arguments (the API's schema documents the same, `app.web.bodies`)."""


@dataclass
class Reply:
    """The answer to one command. `code` is an HTTP status (200, 202, 403, 404, 409, 422, 503)."""

    code: int
    message: str = ""
    data: Any = None

    @property
    def ok(self) -> bool:
        return self.code < 400


class Invalid(ValueError):
    """A command's input is wrong (422) or conflicts with the state (409, 404); carries the status."""

    def __init__(self, message: str, code: int = 422) -> None:
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class Command:
    """Base of every command. Subclasses set `NAME` and `ROLE` (`register` puts them in `COMMANDS`)."""

    NAME: ClassVar[str] = ""
    ROLE: ClassVar[Role] = "integrator"

    def args(self) -> dict[str, Any]:
        """The arguments as plain data (the audit log)."""
        return {f.name: _plain(getattr(self, f.name)) for f in fields(self)}


COMMANDS: dict[str, type[Command]] = {}


def register(name: str, role: Role) -> Any:
    """Class decorator: give a command its name and role and list it in `COMMANDS`."""

    def deco(cls: type[Command]) -> type[Command]:
        cls.NAME, cls.ROLE = name, role
        COMMANDS[name] = cls
        return cls

    return deco


# ---- argument checks -----------------------------------------------------------------------------------


def number(v: Any, name: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    """A finite number in [lo, hi] (booleans are not numbers). Raises Invalid naming `name`."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise Invalid(f"{name} must be a number, got {v!r}")
    x = float(v)
    if not math.isfinite(x):
        raise Invalid(f"{name} must be finite")
    if not lo <= x <= hi:
        raise Invalid(f"{name} must lie in [{lo:g}, {hi:g}], got {x:g}")
    return x


def integer(v: Any, name: str, lo: int, hi: int) -> int:
    """A whole number in [lo, hi] (booleans are not numbers). Raises Invalid naming `name`."""
    if isinstance(v, bool) or not isinstance(v, int):
        raise Invalid(f"{name} must be an integer, got {v!r}")
    if not lo <= v <= hi:
        raise Invalid(f"{name} must lie in [{lo}, {hi}], got {v}")
    return v


def _object_id(v: Any, name: str = "object_id") -> int:
    return integer(v, name, 1, MAX_OBJECT_ID)


def _name(v: Any, what: str) -> str:
    if not isinstance(v, str) or not NAME_RE.match(v):
        raise Invalid(f"{what} must be 1-40 letters, digits, '-', '_' or '.'")
    return v


def _plan_id(v: Any) -> str:
    if not isinstance(v, str) or not PLAN_ID_RE.match(v):
        raise Invalid("plan_id must be a plan's id (1-64 letters, digits, '-' or '_')")
    return v


def _plain(v: Any) -> Any:
    if isinstance(v, Category):
        return {"name": v.name, "prompts": list(v.prompts), "place": list(v.place)}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    return v


# ---- tuning (integrator) -------------------------------------------------------------------------------


@register("weights", "integrator")
@dataclass(frozen=True)
class SetWeights(Command):
    """Eq. 2's weights w_theta, w_d, w_g (normalised to sum to 1); re-ranks the current frame."""

    w_theta: float
    w_d: float
    w_g: float

    def __post_init__(self) -> None:
        self.weights()

    def weights(self) -> Weights:
        try:
            return Weights.normalised(self.w_theta, self.w_d, self.w_g)
        except ValueError as e:
            raise Invalid(str(e)) from None


def ranged(v: Any, name: str, key: str) -> float:
    """A number within the cell file's range for `key` (`core.config.ranges`: the API and the file agree).
    Raises Invalid naming `name`."""
    x = number(v, name)
    if problem := RANGES[key].problem(name, x):
        raise Invalid(problem)
    return x


@register("grasp", "integrator")
@dataclass(frozen=True)
class SetGrasp(Command):
    """Alg. 2's suction parameters (None keeps one as it is); re-grasps the current frame."""

    cup_radius_m: float | None = None
    phi_deg: float | None = None
    delta_deg: float | None = None
    psi: int | None = None

    def __post_init__(self) -> None:
        for name in ("cup_radius_m", "phi_deg", "delta_deg"):
            if getattr(self, name) is not None:
                ranged(getattr(self, name), name, f"grasp.{name}")
        if self.psi is not None:
            psi = RANGES["grasp.psi"]
            integer(self.psi, "psi", int(psi.lo), int(psi.hi))

    def changes(self) -> dict[str, float | int]:
        return {k: v for k, v in asdict(self).items() if v is not None}


@register("reset_tuning", "integrator")
@dataclass(frozen=True)
class ResetTuning(Command):
    """Back to the cell file's weights and suction parameters."""


@register("profile_save", "integrator")
@dataclass(frozen=True)
class SaveProfile(Command):
    """Save the current weights and suction parameters under a name."""

    name: str

    def __post_init__(self) -> None:
        _name(self.name, "a profile name")


@register("profile_load", "integrator")
@dataclass(frozen=True)
class LoadProfile(Command):
    """Load a saved profile's weights and suction parameters."""

    name: str

    def __post_init__(self) -> None:
        _name(self.name, "a profile name")


@register("freeze", "integrator")
@dataclass(frozen=True)
class Freeze(Command):
    """Freeze the current frame (no captures while tuning) or go live again."""

    frozen: bool

    def __post_init__(self) -> None:
        if not isinstance(self.frozen, bool):
            raise Invalid("frozen must be true or false")


# ---- vocabulary and teaching (integrator) --------------------------------------------------------------


@register("vocabulary", "integrator")
@dataclass(frozen=True)
class SetVocabulary(Command):
    """Replace the category vocabulary; `renames` (old -> new) carries taught examples to a new name."""

    categories: tuple[Category, ...]
    renames: dict[str, str] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "categories", parse_categories(self.categories))
        r = self.renames
        if r is not None and (
            not isinstance(r, dict)
            or not all(isinstance(k, str) and isinstance(v, str) for k, v in r.items())
        ):
            raise Invalid("renames must map old category names to new ones")


@register("teach", "integrator")
@dataclass(frozen=True)
class Teach(Command):
    """Teach an object of a frame as an example of a category (`frame_id`: the frame it was clicked in;
    refused with 409 when the scene has changed since)."""

    object_id: int
    category: str
    frame_id: int | None = None

    def __post_init__(self) -> None:
        _object_id(self.object_id)
        if not isinstance(self.category, str) or not self.category:
            raise Invalid("category must be a category name")
        if self.frame_id is not None:
            integer(self.frame_id, "frame_id", 0, 2**62)


@register("reclassify", "integrator")
@dataclass(frozen=True)
class Reclassify(Command):
    """Classify the current frame's objects again (after teaching)."""


# ---- picking (operator) --------------------------------------------------------------------------------


@register("target", "operator")
@dataclass(frozen=True)
class SetTarget(Command):
    """Override the target with an object of the current frame, or None for Alg. 1's target."""

    object_id: int | None

    def __post_init__(self) -> None:
        if self.object_id is not None:
            _object_id(self.object_id)


@register("mode", "operator")
@dataclass(frozen=True)
class SetMode(Command):
    """Picking mode: manual approval, automatic, or approve-by-exception."""

    mode: Mode

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise Invalid(f"mode must be one of {', '.join(MODES)}")


@register("approve", "operator")
@dataclass(frozen=True)
class Approve(Command):
    """Approve the offered plan (single use, expires, only for the current frame)."""

    plan_id: str

    def __post_init__(self) -> None:
        _plan_id(self.plan_id)


@register("reject", "operator")
@dataclass(frozen=True)
class Reject(Command):
    """Skip the offered plan's object on this frame; the next target is offered."""

    plan_id: str

    def __post_init__(self) -> None:
        _plan_id(self.plan_id)


@register("stop", "operator")
@dataclass(frozen=True)
class Stop(Command):
    """Stop any motion now (`Controller.submit` calls the executor at once, before the queue)."""


@register("acknowledge", "operator")
@dataclass(frozen=True)
class Acknowledge(Command):
    """A person looked at a fault or a stop: back to idle (never unlocks a protective stop)."""


@register("capture", "operator")
@dataclass(frozen=True)
class Capture(Command):
    """Capture and process a new frame now."""


@register("refill", "operator")
@dataclass(frozen=True)
class RefillBin(Command):
    """The simulated cell only: a new heap of the same level in the bin (the next seed), then a new frame.
    Refused while a pick is under way, during a replay, and on a real cell (409)."""


# ---- recordings and replay (operator) ------------------------------------------------------------------


@register("record_start", "operator")
@dataclass(frozen=True)
class StartRecording(Command):
    """Start a recording (every frame and the log of what happens)."""


@register("record_stop", "operator")
@dataclass(frozen=True)
class StopRecording(Command):
    """Stop the recording."""


@register("replay", "operator")
@dataclass(frozen=True)
class Replay(Command):
    """Serve a recording as the camera (a dry run: plans on its frames cannot be executed)."""

    name: str

    def __post_init__(self) -> None:
        _name(self.name, "a recording name")


@register("live_camera", "operator")
@dataclass(frozen=True)
class LiveCamera(Command):
    """Back to the cell's camera."""


@register("step", "operator")
@dataclass(frozen=True)
class Step(Command):
    """Step the replay by `n` frames (negative: back)."""

    n: int = 1

    def __post_init__(self) -> None:
        integer(self.n, "n", -MAX_STEP, MAX_STEP)


# ---- calibration (integrator) --------------------------------------------------------------------------


@register("calibrate_start", "integrator")
@dataclass(frozen=True)
class StartCalibration(Command):
    """Start the hand-eye calibration (`app.control.calibration`); `approve_all`: every move of the run
    is approved as it is offered (still checked twice by the executor). Manual picking mode only."""

    approve_all: bool = False
    taught: bool = False
    """Visit the poses recorded with `RecordPose` instead of generated ones."""

    def __post_init__(self) -> None:
        _flag(self.approve_all, "approve_all")
        _flag(self.taught, "taught")


@register("calibrate_record_pose", "integrator")
@dataclass(frozen=True)
class RecordPose(Command):
    """Remember the arm's TCP pose now as a taught calibration pose (moved there on the pendant)."""


@register("calibrate_clear_poses", "integrator")
@dataclass(frozen=True)
class ClearPoses(Command):
    """Forget the taught calibration poses."""


@register("calibrate_approve", "integrator")
@dataclass(frozen=True)
class ApproveMove(Command):
    """Approve the calibration's (or the hover's) waiting move; `rest`: and the later moves of the run."""

    plan_id: str
    rest: bool = False

    def __post_init__(self) -> None:
        _plan_id(self.plan_id)
        _flag(self.rest, "rest")


@register("calibrate_cancel", "integrator")
@dataclass(frozen=True)
class CancelCalibration(Command):
    """End the calibration after the move under way (the way home is offered)."""


@register("calibrate_accept", "integrator")
@dataclass(frozen=True)
class AcceptCalibration(Command):
    """Use the calibration's camera pose from the next frame on, and write it to the cell file."""


@register("calibrate_discard", "integrator")
@dataclass(frozen=True)
class DiscardCalibration(Command):
    """Drop the calibration's result."""


@register("hover", "integrator")
@dataclass(frozen=True)
class Hover(Command):
    """Offer the move that holds the TCP 10 mm above `point` (world, metres: a point of the cloud), to
    check the calibration by eye; approved like a calibration move. Manual picking mode only."""

    point: tuple[float, float, float]

    def __post_init__(self) -> None:
        object.__setattr__(self, "point", _world_point(self.point, "point"))


@register("world_teach", "integrator")
@dataclass(frozen=True)
class TeachWorld(Command):
    """Teach the world frame from the current frame's floor and two clicked, diagonally opposite floor
    corners (world points as the cloud shows them: c1 the world's -x -y corner, c2 the +x +y one) and the
    floor's inner length (x) and width (y), metres. Waits for `AcceptWorld`."""

    c1: tuple[float, float, float]
    c2: tuple[float, float, float]
    length_m: float
    width_m: float

    def __post_init__(self) -> None:
        for name in ("c1", "c2"):
            object.__setattr__(self, name, _world_point(getattr(self, name), name))
        object.__setattr__(self, "length_m", number(self.length_m, "length_m", 0.05, 3.0))
        object.__setattr__(self, "width_m", number(self.width_m, "width_m", 0.05, 3.0))


@register("world_accept", "integrator")
@dataclass(frozen=True)
class AcceptWorld(Command):
    """Use the taught world frame (robot.base_in_world) from now on and write it to the cell file."""


@register("world_discard", "integrator")
@dataclass(frozen=True)
class DiscardWorld(Command):
    """Drop the taught world frame."""


def _world_point(v: Any, name: str) -> tuple[float, float, float]:
    """A point of the world, [x, y, z] metres within 10 m of its origin. Raises Invalid naming `name`."""
    if not isinstance(v, (list, tuple)) or len(v) != 3:
        raise Invalid(f"{name} must be [x, y, z], metres in the world")
    x, y, z = (number(c, name, -10.0, 10.0) for c in v)
    return x, y, z


def _flag(v: Any, name: str) -> bool:
    if not isinstance(v, bool):
        raise Invalid(f"{name} must be true or false, got {v!r}")
    return v


def parse_categories(raw: Any) -> tuple[Category, ...]:
    """Categories from a list of `Category` or of `{"name", "prompts", "place"}` dicts. Raises Invalid."""
    if not isinstance(raw, (list, tuple)) or not raw:
        raise Invalid("categories must be a non-empty list")
    if len(raw) > MAX_CATEGORIES:
        raise Invalid(f"at most {MAX_CATEGORIES} categories")
    out: list[Category] = []
    for i, c in enumerate(raw):
        if isinstance(c, Category):
            c = _plain(c)
        if not isinstance(c, dict):
            raise Invalid(f"categories[{i}] must be an object")
        name = c.get("name")
        if (
            not isinstance(name, str)
            or not name.strip()
            or len(name) > MAX_CATEGORY_NAME
            or name.strip() == "unknown"
        ):
            raise Invalid(
                f"categories[{i}].name must be a non-empty name (not 'unknown'), "
                f"at most {MAX_CATEGORY_NAME} characters"
            )
        prompts = c.get("prompts", [])
        if (
            not isinstance(prompts, (list, tuple))
            or len(prompts) > MAX_PROMPTS
            or not all(isinstance(p, str) and len(p) <= MAX_PROMPT_CHARS for p in prompts)
        ):
            raise Invalid(
                f"categories[{i}].prompts must be a list of at most {MAX_PROMPTS} strings "
                f"of at most {MAX_PROMPT_CHARS} characters"
            )
        place = c.get("place", (0.0, -0.45, 0.15))
        if not isinstance(place, (list, tuple)) or len(place) != 3:
            raise Invalid(f"categories[{i}].place must be [x, y, z]")
        xyz = tuple(ranged(v, f"categories[{i}].place", "vocabulary.categories.place") for v in place)
        out.append(Category(name.strip(), list(prompts), xyz))  # type: ignore[arg-type]
    names = [c.name for c in out]
    if len(set(names)) != len(names):
        raise Invalid("category names must be unique")
    return tuple(out)
