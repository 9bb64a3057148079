"""A failure memory for the pick loop: do not try the same spot again, and move on after repeated failures.

A real suction cell that fails a pick does not send the cup back to the same point on the next frame:
the part is usually still there, in the same pose, and fails the same way (wedged under a neighbour, a
face too tilted for the arm, a seal that leaks). `FailureMemory` remembers where recent picks failed and
tells the ranking (`pipeline.ranking.rank`) which candidates of the next frame's `PipelineResult` to reject
(`reasons`):

1. rejects every suction candidate within `radius_m` of a remembered failure (reason `failed_before`),
   so the object's next-best point elsewhere on it is tried instead;
2. after `max_failures` failures on one object (the perceived object under the failed point in the new
   frame), rejects all of that object's candidates, so Alg. 1's target rule moves on to the next object;
3. never leaves the cell without a target because of itself: when its rejections would leave no object
   with a suction point, the object-level skip is dropped, then the point-level one (the cell retries).

A failure is forgotten after `ttl_attempts` later attempts (the heap changes as parts are removed), or,
with `forget_on_change` (`executor.forget_failures = "on-change"`), once the heap around it has changed:
`observe` keeps, for each failure, a coarse height map of the first frame after it (the highest point in
each 1 cm cell within `change_radius_m` of the failed point) and forgets the failure when a later frame's
map differs there by more than `change_step_m` in more than `change_share` of the cells (a neighbour was
taken away, the part moved or was moved). Parts that failed stay skipped while nothing around them moves,
however many attempts go elsewhere.
The memory lives in world coordinates (result coordinates of frames with a pose), so it survives the
segmenter renumbering objects between frames.

Only a grasp's own outcome belongs here (a seal that did not form, a part that slipped or dropped): a
stop, a fault of the arm or a lost link says nothing about the point, and is not recorded.

Usage (the bench's pick loop, `sim/bench.py`; a dashboard's controller does the same)::

    memory = FailureMemory.for_cell(cfg.executor)
    result = pipeline.run(frame)
    memory.observe(result)  # forgets the failures whose surroundings changed (on-change)
    ranking = rank(result, weights, memory)
    ...pick ranking.target's best point...
    memory.record(point, success)  # after every attempt

`to_json` / `from_json` carry the memory into a recording, so `seg2grasp rerun` ranks each recorded frame
with the memory the cell had then.

Thread: one memory per pick loop; call `record` and `observe` from the loop's thread; `reasons` only reads
it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from core.config import ExecutorConfig
from pipeline.result import REASONS, PipelineResult

FAILED_BEFORE = REASONS.index("failed_before")


@dataclass
class Failure:
    """One remembered failed attempt."""

    point: npt.NDArray[np.float64]
    """The suction point that failed, (3,), result coordinates (metres)."""
    attempt: int
    """The memory's attempt counter when it failed."""
    reason: str = ""
    reference: npt.NDArray[np.float64] | None = None
    """`forget_on_change`: the height map around the point in the first frame after the failure
    (`FailureMemory.observe`), None until that frame."""


@dataclass
class FailureMemory:
    """Remembers failed suction points and steers the next frame's choice away from them."""

    radius_m: float = 0.03
    """Candidates within this distance of a remembered failure are rejected (about two cup radii)."""
    max_failures: int = 2
    """After this many remembered failures on one object, its candidates are all rejected (move on)."""
    ttl_attempts: int = 8
    """A failure is forgotten after this many later attempts."""
    match_m: float = 0.02
    """A failure belongs to the object whose cloud point is nearest to it, when within this distance."""
    forget_on_change: bool = False
    """Forget a failure when the heap around it has changed (`observe`), not after `ttl_attempts`."""
    change_radius_m: float = 0.05
    """`observe` compares the heights within this distance of a failed point (horizontally), metres."""
    change_step_m: float = 0.01
    """A 1 cm cell of that map has changed when its highest point moved by more than this, metres."""
    change_share: float = 0.2
    """The heap around a failure has changed when more than this share of the cells seen in both frames
    has."""
    max_kept: int = 64
    """At most this many failures are kept (the oldest go first)."""
    failures: list[Failure] = field(default_factory=list)
    attempts: int = 0

    @staticmethod
    def for_cell(cfg: ExecutorConfig) -> FailureMemory:
        """The memory of a cell file's pick loop (`executor.forget_failures`)."""
        return FailureMemory(forget_on_change=cfg.forget_failures == "on-change")

    def record(self, point: npt.ArrayLike, success: bool, reason: str = "") -> None:
        """Note one attempt at `point`, (3,); a failure is remembered, a success only ages the memory."""
        self.attempts += 1
        if not success:
            self.failures.append(Failure(np.asarray(point, dtype=np.float64).copy(), self.attempts, reason))
        if not self.forget_on_change:
            self.failures = [f for f in self.failures if self.attempts - f.attempt < self.ttl_attempts]
        del self.failures[: -self.max_kept]

    def observe(self, result: PipelineResult) -> None:
        """`forget_on_change`: note a new frame; each failure's first frame after it becomes its reference,
        and a failure whose surroundings have changed since is forgotten (module docstring). Does nothing
        otherwise, or for a frame without a cloud."""
        if not self.forget_on_change or not self.failures or result.points is None:
            return
        pts = np.asarray(result.points, np.float64).reshape(-1, 3)
        pts = pts[np.any(pts != 0, axis=1)]  # (0, 0, 0): no depth
        keep = []
        for f in self.failures:
            now = self._height_map(pts, f.point)
            if f.reference is None:
                f.reference = now
            elif self._changed(f.reference, now):
                continue
            keep.append(f)
        self.failures = keep

    def _height_map(
        self, pts: npt.NDArray[np.float64], centre: npt.NDArray[np.float64]
    ) -> npt.NDArray[np.float64]:
        """The highest point's height in each 1 cm cell of the square of `change_radius_m` around `centre`
        (horizontal coordinates), NaN where no point falls, (n, n)."""
        r, cell = self.change_radius_m, 0.01
        n = max(1, round(2 * r / cell))
        d = pts[:, :2] - centre[:2]
        sel = np.all(np.abs(d) < r, axis=1)
        grid = np.full(n * n, -np.inf)
        idx = np.clip(((d[sel] + r) / cell).astype(np.int64), 0, n - 1)
        np.maximum.at(grid, idx[:, 0] * n + idx[:, 1], pts[sel, 2])
        grid[np.isinf(grid)] = np.nan
        return grid.reshape(n, n)

    def _changed(self, before: npt.NDArray[np.float64], now: npt.NDArray[np.float64]) -> bool:
        both = ~np.isnan(before) & ~np.isnan(now)
        if not both.any():
            return True  # nothing left to compare: the view of it is gone, so is the reason to skip it
        moved = np.abs(now[both] - before[both]) > self.change_step_m
        return float(moved.mean()) > self.change_share

    def clear(self) -> None:
        """Forget everything (a new heap, a new bin)."""
        self.failures.clear()
        self.attempts = 0

    def points(self) -> npt.NDArray[np.float64]:
        """The remembered failed points, (K, 3)."""
        return np.array([f.point for f in self.failures], dtype=np.float64).reshape(-1, 3)

    def allowed(self, points: npt.NDArray[np.floating]) -> npt.NDArray[np.bool_]:
        """Which of `points`, (..., 3), lie farther than `radius_m` from every remembered failure, (...)."""
        f = self.points()
        if len(f) == 0:
            return np.ones(points.shape[:-1], bool)
        flat = np.asarray(points, np.float64).reshape(-1, 3)
        d2 = ((flat[:, None, :] - f[None, :, :]) ** 2).sum(axis=-1)
        return (d2.min(axis=1) > self.radius_m**2).reshape(points.shape[:-1])

    def failures_per_object(self, result: PipelineResult) -> dict[int, int]:
        """Remembered failures attributed to the objects of `result`: id -> count. A failure belongs to the
        object whose masked cloud point is nearest to it (within `match_m`); others are unattributed."""
        f = self.points()
        if len(f) == 0 or result.masks is None or result.points is None:
            return {}
        labels = result.masks.reshape(-1)
        sel = labels > 0
        if result.normal_ok is not None:
            sel &= result.points.reshape(-1, 3)[:, 2] != 0  # (0, 0, 0) is invalid depth
        pts = result.points.reshape(-1, 3)[sel].astype(np.float64)
        ids = labels[sel]
        if len(pts) == 0:
            return {}
        out: dict[int, int] = {}
        for p in f:
            d2 = ((pts - p) ** 2).sum(axis=1)
            k = int(np.argmin(d2))
            if d2[k] <= self.match_m**2:
                out[int(ids[k])] = out.get(int(ids[k]), 0) + 1
        return out

    def reasons(self, result: PipelineResult) -> dict[int, npt.NDArray[np.int8]]:
        """Per object id, its candidates' rejection codes with the memory's rejections added (new arrays;
        `result` is not changed): candidates near a remembered failure, and every candidate of an object
        that failed `max_failures` times, become `failed_before`; see the module docstring for the rule
        that never leaves the cell without a pickable object because of the memory. Empty without
        failures."""
        if not self.failures:
            return {}
        original = {o.id: o.candidates.reason for o in result.objects}
        near: dict[int, npt.NDArray[np.bool_]] = {}
        for o in result.objects:
            c = o.candidates
            near[o.id] = (~self.allowed(c.points)) & (c.reason == 0) if len(c) else np.zeros(0, bool)
        counts = self.failures_per_object(result)
        skip = {oid for oid, n in counts.items() if n >= self.max_failures}

        def pickable(with_skip: bool, with_near: bool) -> bool:
            for o in result.objects:
                if with_skip and o.id in skip:
                    continue
                ok = original[o.id] == 0
                if with_near:
                    ok &= ~near[o.id]
                if ok.any():
                    return True
            return False

        any_before = pickable(False, False)
        use_skip = bool(skip) and pickable(True, True)
        use_near = use_skip or pickable(False, True) or not any_before
        out: dict[int, npt.NDArray[np.int8]] = {}
        for o in result.objects:
            reason = original[o.id].copy()
            if use_near:
                reason[near[o.id]] = FAILED_BEFORE
            if use_skip and o.id in skip:
                reason[reason == 0] = FAILED_BEFORE
            out[o.id] = reason
        return out

    def to_json(self) -> dict[str, object]:
        """The memory as plain data (a recording's `memory` line)."""
        return {
            "attempts": self.attempts,
            "failures": [
                {"point": [float(x) for x in f.point], "attempt": f.attempt, "reason": f.reason}
                for f in self.failures
            ],
        }

    @staticmethod
    def from_json(doc: dict[str, object], **params: float) -> FailureMemory:
        """A memory from `to_json`'s document (radius and limits from `params`, else the defaults)."""
        mem = FailureMemory(**params)  # type: ignore[arg-type]
        mem.attempts = int(doc.get("attempts", 0))  # type: ignore[call-overload]
        for f in doc.get("failures", []):  # type: ignore[union-attr]
            point = np.asarray(f["point"], np.float64)
            mem.failures.append(Failure(point, int(f["attempt"]), str(f["reason"])))
        return mem
