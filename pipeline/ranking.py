"""The ranking: SP_opt per object and the target T, as one pure step over perception's result.

`rank(result, weights, memory, override, skipped)` takes a `PipelineResult` (perception's immutable output)
with everything that decides the choice but is not in the frame:

- the score weights (Eq. 2: FinalScore = w_theta S_theta + w_d S_d + w_g S_g);
- a failure memory (`pipeline.memory.FailureMemory`): candidates near recently failed points, and objects
  that failed too often, are rejected with the reason `failed_before`;
- the operator's target override and the objects skipped on this frame;

and returns a new `Ranking`: per object its candidates' rejection codes, its best candidate (SP_opt,
NV_opt) and why it has none, Alg. 1's target among the pickable objects (`filtering.target_rule`) and the
effective target (the override when it is pickable, else Alg. 1's target among the objects not skipped).
It is the only code that chooses a best candidate or a target: `detect`, `rerun`, the bench and the
dashboard all call it. It never changes its inputs, and a `Ranking` is immutable, so a ranking published
to other threads (the dashboard's snapshots) stays consistent while a newer one is made.

Any thread may call `rank` (it reads the memory under the caller's ownership of it; see
`pipeline.memory`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from pipeline.result import (
    REASONS,
    TERMS,
    Candidates,
    ObjectResult,
    PipelineResult,
    TargetRule,
    Weights,
)

if TYPE_CHECKING:
    from pipeline.memory import FailureMemory

FREE_OCCLUSION = 0.1
"""The "highest-free" rule's limit on `ObjectResult.occluded`."""


@dataclass(frozen=True)
class RankedObject:
    """One object of a ranked frame: perception's object and what the ranking chose on it."""

    object: ObjectResult
    reason: npt.NDArray[np.int8]
    """Rejection code per candidate, (N,): Alg. 2's, plus `failed_before` from the failure memory."""
    best: int | None
    """Index into the candidates of (SP_opt, NV_opt), or None."""
    rejected: str | None
    """Why the object offers no suction point (None when it does)."""
    skipped: bool = False
    """The operator skipped it on this frame (it is not the automatic target)."""

    def __post_init__(self) -> None:
        self.reason.setflags(write=False)

    @property
    def id(self) -> int:
        return self.object.id

    @property
    def label(self) -> str:
        return self.object.label

    @property
    def label_confidence(self) -> float:
        return self.object.label_confidence

    @property
    def candidates(self) -> Candidates:
        return self.object.candidates

    @property
    def mask(self) -> npt.NDArray[np.bool_]:
        return self.object.mask

    @property
    def centroid(self) -> npt.NDArray[np.float64]:
        return self.object.centroid

    @property
    def occluded(self) -> float:
        return self.object.occluded

    @property
    def pickable(self) -> bool:
        return self.best is not None

    def point(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """(SP_opt, NV_opt) as float64 (3,) arrays. Only for a pickable object."""
        assert self.best is not None, f"object {self.id} has no suction point"
        c = self.object.candidates
        return c.points[self.best].astype(np.float64), c.normals[self.best].astype(np.float64)

    def score(self, weights: Weights) -> float | None:
        """FinalScore of SP_opt under `weights` (the ranking's), or None."""
        if self.best is None:
            return None
        return float(self.object.candidates.terms[self.best].astype(np.float64) @ weights.as_array())


@dataclass(frozen=True)
class Ranking:
    """A ranked frame: perception's result with the choices that `rank` made on it (immutable)."""

    result: PipelineResult
    weights: Weights
    objects: tuple[RankedObject, ...]
    alg1_target: int | None
    """Alg. 1's target T among every object that offers a suction point."""
    target: int | None
    """The effective target: the override when it offers a suction point, else Alg. 1's T among the
    objects that were not skipped."""
    override: int | None = None
    skipped: frozenset[int] = frozenset()

    def object(self, object_id: int | None) -> RankedObject | None:
        return next((o for o in self.objects if o.id == object_id), None) if object_id is not None else None

    @property
    def coordinates(self) -> str:
        return self.result.coordinates

    def to_json(self) -> dict[str, Any]:
        """The `detect --json` document."""
        r = self.result
        return {
            "coordinates": r.coordinates,
            "target": self.target,
            "objects": [
                {
                    "id": o.id,
                    "area_px": o.object.area_px,
                    "centroid": [round(float(x), 5) for x in o.object.centroid],
                    "plane_area_m2": round(float(o.object.plane_area_m2), 6),
                    "label": o.label,
                    "label_confidence": round(float(o.label_confidence), 4),
                    "suction": suction_json(o, self.weights),
                    "rejected": o.rejected,
                }
                for o in self.objects
            ],
            "timings_ms": {k: round(float(v), 2) for k, v in r.timings_ms.items()},
        }


def suction_json(o: RankedObject, weights: Weights) -> dict[str, Any] | None:
    """One object's `"suction"` entry of the `detect --json` document, or None."""
    if o.best is None:
        return None
    c = o.object.candidates
    t = c.terms[o.best].astype(float)
    return {
        "point": [round(float(x), 5) for x in c.points[o.best]],
        "normal": [round(float(x), 5) for x in c.normals[o.best]],
        "score": round(float(t @ weights.as_array()), 5),
        # S_theta, S_d, S_g; "angle", "distance", "count" are the same values under the names of the
        # original `detect --json` contract, kept so that its readers go on working.
        "terms": {
            **{n: round(float(x), 5) for n, x in zip(TERMS, t, strict=True)},
            **{n: round(float(x), 5) for n, x in zip(("angle", "distance", "count"), t, strict=True)},
        },
    }


def rejection_summary(reason: npt.NDArray[np.int8]) -> str:
    """Why an object offers no suction point, e.g. "no candidate: cup_off_surface (34), near_wall (3)"."""
    if len(reason) == 0:
        return "no candidate: no valid surface normal on the mask"
    codes, counts = np.unique(reason, return_counts=True)
    parts = sorted(
        ((int(n), REASONS[int(c)]) for c, n in zip(codes, counts, strict=True) if c != 0), reverse=True
    )
    return "no candidate: " + ", ".join(f"{name} ({n})" for n, name in parts)


def rank(
    result: PipelineResult,
    weights: Weights,
    memory: FailureMemory | None = None,
    override: int | None = None,
    skipped: frozenset[int] | set[int] = frozenset(),
) -> Ranking:
    """Rank `result` under `weights`, the failure memory's rejections, the override and the skips (see the
    module docstring). Pure: returns a new `Ranking`, changes none of its inputs."""
    reasons = memory.reasons(result) if memory is not None else {}
    skipped = frozenset(skipped)
    ranked = []
    for o in result.objects:
        reason = reasons.get(o.id, o.candidates.reason)
        best = o.candidates.best(weights, reason)
        if best is not None:
            rejected = None
        elif o.unusable is not None:
            rejected = o.unusable
        else:
            rejected = rejection_summary(reason)
        ranked.append(RankedObject(o, np.array(reason, np.int8), best, rejected, o.id in skipped))
    objects = tuple(ranked)
    prefer = {
        "hold_tilt_deg": result.hold_tilt_deg,
        "wall_clearance_m": result.wall_clearance_m,
        "max_overhang": result.max_overhang,
    }
    alg1 = choose_target(objects, result.target_rule, result.camera_position, result.up, **prefer)
    chosen = next((o for o in objects if o.id == override and o.pickable), None)
    if chosen is not None:
        target: int | None = chosen.id
    elif skipped:
        pool = tuple(o for o in objects if not o.skipped)
        target = choose_target(pool, result.target_rule, result.camera_position, result.up, **prefer)
    else:
        target = alg1
    return Ranking(result, weights, objects, alg1, target, override, skipped)


def choose_target(
    objects: tuple[RankedObject, ...],
    rule: TargetRule,
    camera_position: npt.NDArray[np.float64],
    up: npt.NDArray[np.float64],
    hold_tilt_deg: float = 90.0,
    wall_clearance_m: float = 0.0,
    max_overhang: float = 1.0,
) -> int | None:
    """Alg. 1's target T among the objects that offer a suction point: the highest centroid along `up`
    ("highest", the paper), or the centroid nearest to the camera ("nearest", the authors' code), or the
    highest among those with at most `FREE_OCCLUSION` of their border under a higher neighbour
    ("highest-free": not a part pinned under others; the highest of all when none is free). Below 1,
    `max_overhang` first narrows the objects to those with at most that `ObjectResult.overhang` (no
    neighbour stands over them; all of them when none has); below 90, `hold_tilt_deg` then narrows them to
    those whose SP_opt's normal tilts at most that from `up` (all of them when none does); above 0,
    `wall_clearance_m` then narrows them to those at least that far from the bin's walls
    (`ObjectResult.wall_gap_m`; all of them when none is)."""
    ranked = [o for o in objects if o.pickable]
    if max_overhang < 1.0:
        open_above = [o for o in ranked if o.object.overhang <= max_overhang]
        ranked = open_above or ranked
    if hold_tilt_deg < 90.0:
        cos_limit = float(np.cos(np.radians(hold_tilt_deg)))
        level = [o for o in ranked if float(o.point()[1] @ up) >= cos_limit]
        ranked = level or ranked
    if wall_clearance_m > 0.0:
        clear = [o for o in ranked if o.object.wall_gap_m >= wall_clearance_m]
        ranked = clear or ranked
    pickable = [o.object for o in ranked]
    if not pickable:
        return None
    if rule == "highest-free":
        free = [o for o in pickable if o.occluded <= FREE_OCCLUSION]
        return max(free or pickable, key=lambda o: float(o.centroid @ up)).id
    if rule == "highest":
        return max(pickable, key=lambda o: float(o.centroid @ up)).id
    return min(pickable, key=lambda o: float(np.linalg.norm(o.centroid - camera_position))).id


def single_point_ranking(
    point: tuple[float, float, float],
    normal: tuple[float, float, float],
    label: str = "box",
    object_id: int = 1,
    source: str = "sim",
    frame_age_s: float | None = 0.0,
) -> Ranking:
    """A ranked world-frame frame with one object whose only candidate, its best, is (point, normal): a pick
    at a given point (the planner's tests, `bench/bench_robot.py`). `source` and `frame_age_s` are the
    frame's as `PipelineResult` carries them (default: a fresh frame of the simulated cell's camera, the
    default `camera.backend`)."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    cands = Candidates(
        points=np.array([point], np.float32),
        normals=np.array([n], np.float32),
        pixels=np.zeros((1, 2), np.int32),
        terms=np.full((1, 3), 0.8, np.float32),
        reason=np.zeros(1, np.int8),
    )
    obj = ObjectResult(
        id=object_id,
        mask=np.ones((4, 4), bool),
        centroid=np.asarray(point, float),
        plane_normal=n,
        plane_area_m2=0.01,
        candidates=cands,
        label=label,
        label_confidence=0.9,
    )
    return rank(PipelineResult("world", (obj,), source=source, frame_age_s=frame_age_s), Weights())
