"""Typed results of the perception pipeline: what one frame holds, immutable once made.

`PipelineResult` is perception's output for one frame (`pipeline.run.Pipeline.run`): the masks, every
object's Alg. 1 plane, Alg. 2's suction candidates with their three score terms, and the labels. It holds
nothing that depends on the score weights or on the cell's history: choosing SP_opt per object and the
target T under given weights, a failure memory and an operator's override is the ranking's job
(`pipeline.ranking.rank`), which returns a new `Ranking` and never changes the result. The arrays of a
result are read-only (numpy's writeable flag is off), so a reader on another thread always sees one
consistent frame.

Suction candidates of one object are one packed set of arrays (`Candidates`), so re-ranking after an
operator moves a weight is a vectorised dot product, with no new capture.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from core.config import GraspConfig

TargetRule = Literal["highest", "nearest", "highest-free"]

Reason = Literal[
    "", "too_steep", "cup_off_surface", "near_wall", "outside_workspace", "failed_before", "off_centre"
]
REASONS: tuple[Reason, ...] = (
    "",
    "too_steep",
    "cup_off_surface",
    "near_wall",
    "outside_workspace",
    "failed_before",
    "off_centre",
)
"""Rejection reasons of a candidate, by code (index); code 0 is a valid candidate.

- too_steep: its normal's elevation is not above delta (Alg. 2's angle threshold).
- cup_off_surface: fewer than psi points of the cup disc are on the object within phi (the cup cannot seal).
- near_wall: the cup disc would touch the bin wall (leave the workspace box's side faces minus the margin).
- outside_workspace: the point itself lies outside the workspace box.
- failed_before: a recent pick failed near this point or too often on this object (`pipeline.memory`; set
  only by the ranking, `pipeline.ranking.rank`, never by Alg. 2).
- off_centre: the point lies farther than `grasp.max_com_offset_m`, horizontally, from the object's
  centroid (not in the paper; off by default).
"""


TERMS: tuple[str, str, str] = ("S_theta", "S_d", "S_g")
"""Eq. 2's score terms, in the order of `Candidates.terms`' columns: surface angle, distance to the
centroid, share of graspable points in the cup disc. Their weights are w_theta, w_d, w_g."""
WEIGHT_NAMES: tuple[str, str, str] = ("w_theta", "w_d", "w_g")
MAX_WEIGHT = 1000.0
"""Weights are relative (normalised to sum to 1); a larger raw value is refused rather than overflowing."""


@dataclass(frozen=True)
class Weights:
    """Eq. 2's weights (w_theta, w_d, w_g) of (S_theta, S_d, S_g), normalised to sum to 1."""

    w_theta: float = 0.5
    w_d: float = 0.2
    w_g: float = 0.3

    @staticmethod
    def normalised(w_theta: float, w_d: float, w_g: float) -> Weights:
        """Normalise non-negative finite weights (each at most MAX_WEIGHT) to sum to 1. Raises ValueError
        naming the problem."""
        w = (w_theta, w_d, w_g)
        for name, x in zip(WEIGHT_NAMES, w, strict=True):
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                raise ValueError(f"{name} must be a number, got {x!r}")
            if not math.isfinite(x):
                raise ValueError(f"{name} must be a finite number")
            if x < 0:
                raise ValueError(f"{name} must not be negative")
            if x > MAX_WEIGHT:
                raise ValueError(f"{name} must be at most {MAX_WEIGHT:g} (weights are relative)")
        s = float(sum(w))
        if s <= 0:
            raise ValueError("the weights must not all be zero")
        return Weights(w_theta / s, w_d / s, w_g / s)

    @staticmethod
    def from_config(grasp: GraspConfig) -> Weights:
        """The cell file's weights (`[grasp]` w_theta, w_d, w_g), normalised."""
        return Weights.normalised(grasp.w_theta, grasp.w_d, grasp.w_g)

    def with_weight(self, i: int, value: float) -> Weights:
        """The weights after an operator sets weight `i` (0 w_theta, 1 w_d, 2 w_g) to `value` in [0, 1]: that
        one keeps its value, the other two share the rest in their current proportion (equally when both
        are 0); normalised."""
        v = min(max(float(value), 0.0), 1.0)
        cur = self.as_array()
        others = [j for j in range(3) if j != i]
        rest = float(sum(cur[j] for j in others))
        new = [0.0, 0.0, 0.0]
        new[i] = v
        for j in others:
            new[j] = (1.0 - v) * (cur[j] / rest if rest > 1e-9 else 0.5)
        return Weights.normalised(*new)

    def as_array(self) -> npt.NDArray[np.float64]:
        return np.array([self.w_theta, self.w_d, self.w_g])

    def to_json(self) -> dict[str, float]:
        return {n: round(float(x), 6) for n, x in zip(WEIGHT_NAMES, self.as_array(), strict=True)}


@dataclass(frozen=True)
class Candidates:
    """Every suction candidate evaluated on one object (N of them), packed."""

    points: npt.NDArray[np.float32]
    """Candidate suction points, (N, 3), metres, result coordinates (world, or camera without a pose)."""
    normals: npt.NDArray[np.float32]
    """Unit normals of each candidate's fitted plane, (N, 3), out of the surface toward the camera."""
    pixels: npt.NDArray[np.int32]
    """Image position (row, col) of each candidate, (N, 2)."""
    terms: npt.NDArray[np.float32]
    """Normalised score terms (S_theta, S_d, S_g) in [0, 1], (N, 3) (column order: `TERMS`)."""
    reason: npt.NDArray[np.int8]
    """Alg. 2's rejection code per candidate, (N,), an index into REASONS; 0 = valid."""

    def __post_init__(self) -> None:
        for a in (self.points, self.normals, self.pixels, self.terms, self.reason):
            a.setflags(write=False)

    def __len__(self) -> int:
        return int(self.points.shape[0])

    @staticmethod
    def empty() -> Candidates:
        return Candidates(
            np.zeros((0, 3), np.float32),
            np.zeros((0, 3), np.float32),
            np.zeros((0, 2), np.int32),
            np.zeros((0, 3), np.float32),
            np.zeros((0,), np.int8),
        )

    def scores(self, weights: Weights, reason: npt.NDArray[np.int8] | None = None) -> npt.NDArray[np.float64]:
        """FinalScore (Eq. 2) of every candidate, (N,); rejected candidates (by `reason`, default Alg. 2's)
        get -inf."""
        s = self.terms.astype(np.float64) @ weights.as_array()
        return np.where((self.reason if reason is None else reason) == 0, s, -np.inf)

    def best(self, weights: Weights, reason: npt.NDArray[np.int8] | None = None) -> int | None:
        """Index of the best valid candidate (by `reason`, default Alg. 2's), or None."""
        r = self.reason if reason is None else reason
        if len(self) == 0 or not np.any(r == 0):
            return None
        return int(np.argmax(self.scores(weights, r)))


@dataclass(frozen=True)
class ObjectResult:
    """One segmented object: its mask, Alg. 1's plane, Alg. 2's candidates and its label."""

    id: int
    """Instance id (the mask id when masks were given)."""
    mask: npt.NDArray[np.bool_]
    """Its pixels, (H, W)."""
    centroid: npt.NDArray[np.float64]
    """Centroid C_i of the largest plane's inliers (Alg. 1), (3,), metres."""
    plane_normal: npt.NDArray[np.float64]
    """Unit normal of the largest plane LP_i, (3,), toward the camera."""
    plane_area_m2: float
    """Area of the largest plane's inliers, square metres (A_T for the target)."""
    candidates: Candidates = field(default_factory=Candidates.empty)
    unusable: str | None = None
    """Why perception found no surface to evaluate at all (too few depth readings), else None."""
    label: str = "unknown"
    label_confidence: float = 0.0
    top_k: tuple[tuple[str, float], ...] = ()
    """Best labels with their probabilities."""
    occluded: float = 0.0
    """Fraction of the mask's border next to a higher object (`pipeline.filtering.occluded_fractions`):
    0 for a free part, large for one lying under others (the "highest-free" target rule avoids those)."""
    wall_gap_m: float = math.inf
    """Smallest horizontal distance from the mask's 3-D points to the workspace box's side faces, metres
    (`filtering.wall_clearance_m`); inf without a world pose, and when that preference is off (not
    computed)."""
    overhang: float = 0.0
    """Fraction of the band around the mask taken by a neighbour higher than the object's top
    (`pipeline.filtering.overhangs`, `filtering.max_overhang`); 0 when that preference is off (not
    computed)."""

    def __post_init__(self) -> None:
        for a in (self.mask, self.centroid, self.plane_normal):
            a.setflags(write=False)

    @property
    def area_px(self) -> int:
        return int(self.mask.sum())


@dataclass(frozen=True)
class PipelineResult:
    """Everything the pipeline found in one frame (perception only: see the module docstring)."""

    coordinates: Literal["world", "camera"]
    objects: tuple[ObjectResult, ...]
    source: str = ""
    """Where the frame came from (`Frame.meta["source"]`: "sim", "replay", a camera backend; "" unknown).
    A plan on a replayed frame is never executed (`robot.executor.Executor.offer`)."""
    frame_age_s: float | None = None
    """How old the frame was when perception started on it: seconds since this host received it
    (`Frame.meta["received_monotonic"]`); None when the frame does not say. The executor refuses a plan whose
    frame was older than `camera.max_frame_age_s` (or not from this cell's camera)."""
    target_rule: TargetRule = "highest"
    """Alg. 1's rule for choosing T (`filtering.target_rule`); the ranking applies it."""
    hold_tilt_deg: float = 90.0
    """`filtering.hold_tilt_deg`: the ranking prefers targets whose SP_opt's surface tilts at most this."""
    wall_clearance_m: float = 0.0
    """`filtering.wall_clearance_m`: the ranking prefers targets at least this far from the bin's walls."""
    max_overhang: float = 1.0
    """`filtering.max_overhang`: the ranking prefers targets with at most this `ObjectResult.overhang`."""
    timings_ms: dict[str, float] = field(default_factory=dict)
    """Time of each stage: segmentation, filtering, grasping, classification, total."""
    camera_position: npt.NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    """Camera centre in result coordinates, (3,), for the "nearest" rule."""
    up: npt.NDArray[np.float64] = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    """The "up" direction in result coordinates, (3,): world +z, or camera -z without a pose."""
    masks: npt.NDArray[np.uint16] | None = None
    """The instance ids used, (H, W), 0 = background (the segmenter's, or the given masks)."""
    points: npt.NDArray[np.float32] | None = None
    """The organised cloud in result coordinates, (H, W, 3), metres; (0, 0, 0) where depth is invalid."""
    normals: npt.NDArray[np.float32] | None = None
    """Image-space unit normals in result coordinates toward the camera, (H, W, 3); 0 where invalid."""
    normal_ok: npt.NDArray[np.bool_] | None = None
    """Pixels with a valid normal, (H, W)."""
    workspace_mask: npt.NDArray[np.bool_] | None = None
    """Valid pixels inside the workspace box, (H, W) (every valid pixel without a world pose)."""
    grasp_scene: Any = None
    """The cached inputs of Alg. 2 (`pipeline.grasping.GraspScene`), which `Pipeline.regrasp` reuses."""

    def __post_init__(self) -> None:
        for a in (self.camera_position, self.up, self.masks, self.points, self.normals, self.normal_ok):
            if a is not None:
                a.setflags(write=False)
        if self.workspace_mask is not None:
            self.workspace_mask.setflags(write=False)

    def object(self, object_id: int) -> ObjectResult | None:
        return next((o for o in self.objects if o.id == object_id), None)
