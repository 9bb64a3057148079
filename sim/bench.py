"""Picking episodes in the simulated cell with the paper's metrics (Table I), and the two simple baselines.

An episode (a "set") builds a seeded heap, then repeats: capture a frame, perceive, choose a suction point
with the planner, pick it with the cell's direct routine (`SimCell.pick`: the same suction physics as the
executor's path), until the bin is empty, 3 x N attempts were made, or 10 attempts in a row failed.

Metrics (per set, and pooled over sets):
- pr = successful picks / attempts; or = objects removed (picked and placed; an object knocked out of
  the bin does not count) / objects in the heap. A frame on which the
  planner finds no suction point is not an attempt (it is counted as `no_target_frame`); three in a row
  end the episode.
- sr, per frame: over every frame captured (one per perception), N_s / N_o, where N_o counts the objects
  visible with at least `segmentation.min_area_px` pixels and N_s those whose best-IoU predicted mask has
  IoU >= 0.5 and an area within +-20 % of the true visible area.
- label_accuracy: over successful picks, the predicted label of the picked mask equals the true category.
- picks_per_hour: successes per hour of modelled cycle time (`cycle_time_s`: UR5e motion at the cell's
  speed caps plus the measured perception time of each attempt).

Planners: `seg2grasp` (the pipeline's target T and its SP_opt / NV_opt), `highest-point` (the highest
workspace point with its local normal) and `mask-centroid` (the pixel nearest the 2-D centroid of the
highest segmented mask, with its local normal). All three see the same heaps and the same frames' noise
seeds, and every approach is clamped to the arm's `robot.max_tilt_deg`.

Thread: everything here runs on the caller's thread.
"""

from __future__ import annotations

import copy
import math
import tempfile
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import numpy.typing as npt

from core.config import CellConfig
from pipeline.memory import FailureMemory
from pipeline.metrics import segmentation_counts
from pipeline.ranking import Ranking, rank
from pipeline.result import PipelineResult, Weights
from sim.teaching import TEACH_SEED, teach_from_heaps

Planner = Literal["seg2grasp", "highest-point", "mask-centroid"]
PLANNERS: tuple[Planner, ...] = ("seg2grasp", "highest-point", "mask-centroid")
MAX_FAILS_IN_ROW = 10
MAX_EMPTY_FRAMES = 3
"""An episode also ends after this many frames in a row where the planner finds no suction point."""
GRIP_S, RELEASE_S = 0.3, 0.3
"""Vacuum build-up and release times of the cycle-time model, seconds."""


@dataclass
class Choice:
    """A planner's decision: where to suck, along which normal, and the predicted label."""

    point: npt.NDArray[np.float64]
    normal: npt.NDArray[np.float64]
    label: str
    pixel: tuple[int, int]


def clamp_tilt(n: npt.NDArray[np.float64], max_tilt_deg: float) -> npt.NDArray[np.float64]:
    """The unit normal n turned toward world +z until its tilt is at most `max_tilt_deg`, (3,)."""
    n = n / np.linalg.norm(n)
    if n[2] < 0:
        n = -n
    tilt = math.acos(min(1.0, float(n[2])))
    lim = math.radians(max_tilt_deg)
    if tilt <= lim:
        return n
    h = n[:2] / max(1e-9, float(np.linalg.norm(n[:2])))
    return np.array([h[0] * math.sin(lim), h[1] * math.sin(lim), math.cos(lim)])


def _label_at(result: PipelineResult, pixel: tuple[int, int]) -> str:
    oid = int(result.masks[pixel]) if result.masks is not None else 0
    o = result.object(oid) if oid else None
    return o.label if o is not None else "unknown"


def choose(
    ranking: Ranking,
    planner: Planner,
    cfg: CellConfig | None = None,
    memory: FailureMemory | None = None,
) -> Choice | None:
    """The planner's suction point on one ranked frame (world coordinates), or None.

    seg2grasp takes the ranking's target and its SP_opt / NV_opt (rank the frame with the memory to steer
    it). The baselines only consider points whose cup disc fits inside the workspace's side faces (`cfg`'s
    workspace shrunk by the wall margin and the cup radius), as the pipeline's candidates do, and with a
    `memory` they skip points within its radius of a remembered failure (the same memory for every
    planner)."""
    if planner == "seg2grasp":
        o = ranking.object(ranking.target)
        if o is None:
            return None
        point, normal = o.point()
        c = o.candidates
        return Choice(point, normal, o.label, (int(c.pixels[o.best][0]), int(c.pixels[o.best][1])))
    result = ranking.result
    pts, nrm, ok = result.points, result.normals, result.normal_ok
    usable = result.workspace_mask & ok
    if cfg is not None:
        inset = cfg.workspace.wall_margin_m + cfg.grasp.cup_radius_m
        lo, hi = np.asarray(cfg.workspace.min[:2]) + inset, np.asarray(cfg.workspace.max[:2]) - inset
        usable &= np.all((pts[..., :2] >= lo) & (pts[..., :2] <= hi), axis=-1)
    if memory is not None and memory.failures:
        usable &= memory.allowed(pts)
    if planner == "highest-point":
        z = np.where(usable, pts[..., 2], -1.0).astype(np.float32)
        z = cv2.medianBlur(z, 5)
        z[~usable] = -1.0
        if z.max() <= -1.0:
            return None
        px = np.unravel_index(int(np.argmax(z)), z.shape)
    else:
        best, best_z = None, -math.inf
        for o in result.objects:
            m = o.mask & usable
            if np.count_nonzero(m) < 20:
                continue
            zm = float(np.median(pts[..., 2][m]))
            if zm > best_z:
                best, best_z = m, zm
        if best is None:
            return None
        rows, cols = np.nonzero(best)
        d2 = (rows - rows.mean()) ** 2 + (cols - cols.mean()) ** 2
        k = int(np.argmin(d2))
        px = (int(rows[k]), int(cols[k]))
    px = (int(px[0]), int(px[1]))
    return Choice(pts[px].astype(float), nrm[px].astype(float), _label_at(result, px), px)


def _move_s(dist: float, v: float, a: float) -> float:
    """Trapezoidal-profile duration of a straight move, seconds."""
    if dist <= v * v / a:
        return 2.0 * math.sqrt(dist / a)
    return dist / v + v / a


def cycle_time_s(
    cfg: CellConfig, point: npt.ArrayLike, place: npt.ArrayLike | None, perception_s: float
) -> float:
    """Modelled time of one attempt: perception, home -> approach, approach, grip, and on success lift,
    transfer, release and return; on failure retreat and return. TCP speed `robot.max_linear_speed`, final
    approach `robot.approach_speed`, acceleration `robot.linear_acceleration` (UR5e's usual 1.2 m/s^2)."""
    rc = cfg.robot
    from robot import kinematics

    tcp_home = kinematics.forward(rc.home_q, kinematics.tool_matrix(rc.tool_offset_m))
    home = (rc.T_world_base() @ tcp_home)[:3, 3]
    v, va = rc.max_linear_speed, rc.approach_speed
    a = float(getattr(rc, "linear_acceleration", 1.2))
    p = np.asarray(point, dtype=float)
    above = p + np.array([0.0, 0.0, rc.approach_offset_m])
    t = perception_s + _move_s(float(np.linalg.norm(above - home)), v, a)
    t += _move_s(rc.approach_offset_m, va, a) + GRIP_S
    if place is None:
        return t + _move_s(rc.approach_offset_m, v, a) + _move_s(float(np.linalg.norm(above - home)), v, a)
    dest = np.asarray(place, dtype=float)
    lifted = p + np.array([0.0, 0.0, rc.lift_m])
    t += _move_s(rc.lift_m, v, a) + _move_s(float(np.linalg.norm(dest - lifted)), v, a) + RELEASE_S
    return t + _move_s(float(np.linalg.norm(home - dest)), v, a)


class Bench:
    """Runs sets for one configuration; the classifier is taught once from a separate seeded heap."""

    def __init__(self, cfg: CellConfig, teach_seed: int = TEACH_SEED) -> None:
        from pipeline.classify import make_classifier

        self.cfg = copy.deepcopy(cfg)
        self._tmp = tempfile.TemporaryDirectory(prefix="seg2grasp-bench-")
        self.cfg.classification.exemplar_file = str(Path(self._tmp.name) / "exemplars.json")
        self.classifier = make_classifier(self.cfg, Path(self._tmp.name))
        self.taught = teach_from_heaps(self.cfg, self.classifier, teach_seed)

    def run_set(
        self,
        level: str,
        seed: int,
        planner: Planner = "seg2grasp",
        bin: str = "yellow",  # noqa: A002
        camera_height: float | None = None,
        n_objects: int | None = None,
        max_attempts: int | None = None,
        oracle_masks: bool = False,
        failure_memory: bool = True,
        log: list[dict[str, Any]] | None = None,
        drop_jitter_m: float = 0.0,
    ) -> dict[str, Any]:
        """One episode; returns its per-set record. `oracle_masks`: the pipeline is given the true visible
        masks instead of its segmenter's (isolates grasping from segmentation; sr is then 1).
        `failure_memory`: steer every planner away from recently failed points and on to the next
        object after repeated failures (`pipeline.memory.FailureMemory`); False: the plain loop.
        `log`: when given, one record per attempt is appended (object, reason, approach tilt, ...).
        `drop_jitter_m`: `SimCell`'s perturbation of the heap build (the reproducibility check).
        The record's `objects` counts the objects in the bin when the set starts (a part of the heap that
        did not stay in the bin during the build is not an object of the set)."""
        from pipeline.run import Pipeline
        from sim.cell import SimCell

        t0 = time.perf_counter()
        cell = SimCell(
            self.cfg,
            level,
            seed,
            bin,
            camera_height,
            n_objects=n_objects,
            time_scale=0.0,
            drop_jitter_m=drop_jitter_m,
        )
        cfg = copy.deepcopy(self.cfg)
        cfg.workspace = cell.workspace()
        pipe = Pipeline(cfg, classifier=self.classifier)
        weights = Weights.from_config(cfg.grasp)
        default_place = cfg.vocabulary.unknown_place
        objects = len(cell.remaining_objects())
        limit = 3 * objects if max_attempts is None else min(max_attempts, 3 * objects)
        attempts = successes = fails_in_row = empty_frames = 0
        n_s = n_o = 0
        labels_right = 0
        reasons: Counter[str] = Counter()
        perception_ms: list[float] = []
        cycle_s = 0.0
        memory = FailureMemory() if failure_memory else None
        try:
            while (
                cell.remaining_objects()
                and attempts < limit
                and fails_in_row < MAX_FAILS_IN_ROW
                and empty_frames < MAX_EMPTY_FRAMES
            ):
                frame = cell.render()
                tp = time.perf_counter()
                result = pipe.run(frame, frame.gt_masks if oracle_masks else None)
                ranking = rank(result, weights, memory if planner == "seg2grasp" else None)
                choice = choose(ranking, planner, cfg, memory)
                p_ms = (time.perf_counter() - tp) * 1e3
                perception_ms.append(p_ms)
                assert frame.gt_masks is not None
                s, o = segmentation_counts(frame.gt_masks, result.masks, cfg.segmentation.min_area_px)
                n_s, n_o = n_s + s, n_o + o
                cycle_s += p_ms / 1e3
                if choice is None:  # nothing to attempt: not an attempt, but it costs the perception time
                    reasons["no_target_frame"] += 1
                    empty_frames += 1
                    continue
                empty_frames = 0
                attempts += 1
                normal = clamp_tilt(choice.normal, cfg.robot.max_tilt_deg)
                place = cfg.vocabulary.place_of(choice.label) or default_place
                out = cell.pick(choice.point, normal, place)
                if memory is not None:
                    memory.record(choice.point, out.success, out.reason)
                if log is not None:
                    spec = cell.specs[out.object_id - 1] if out.object_id else None
                    log.append(
                        {
                            "attempt": attempts,
                            "reason": out.reason,
                            "object": spec.name if spec else None,
                            "shape": spec.shape if spec else None,
                            "mass_kg": round(spec.mass_kg, 3) if spec else None,
                            "tilt_deg": round(
                                math.degrees(math.acos(min(1.0, abs(float(choice.normal[2]))))), 1
                            ),
                            "point": [round(float(x), 4) for x in choice.point],
                        }
                    )
                cycle_s += cycle_time_s(cfg, choice.point, place if out.success else None, 0.0)
                if out.success:
                    successes += 1
                    fails_in_row = 0
                    labels_right += int(choice.label == cell.specs[out.object_id - 1].category)
                else:
                    fails_in_row += 1
                    reasons[out.reason] += 1
        finally:
            pipe.close()
            cell.close()
        removed = len(set(cell.delivered))  # carried to a place location; knocked out of the bin is not
        knocked_out = objects - len(cell.remaining_objects()) - removed
        return {
            "seed": seed,
            "level": level,
            "planner": planner,
            "bin": bin,
            "camera_height": cell.camera_height,
            "objects": objects,
            "heap_objects": len(cell.specs),
            "attempts": attempts,
            "successes": successes,
            "removed": removed,
            "pr": _rate(successes, attempts),
            "or": _rate(removed, objects),
            "sr": _rate(n_s, n_o),
            "segmented": n_s,
            "visible": n_o,
            "labels_right": labels_right,
            "failures": dict(reasons),
            "knocked_out": knocked_out,
            "cycle_s": round(cycle_s, 2),
            "perception_ms": [round(x, 1) for x in perception_ms],
            "wall_s": round(time.perf_counter() - t0, 2),
        }

    def close(self) -> None:
        self._tmp.cleanup()


def _rate(n: float, d: float) -> float:
    """n / d rounded to 4 places; 0 when there is nothing to divide by."""
    return round(n / d, 4) if d else 0.0


def summarise(level: str, sets: list[dict[str, Any]]) -> dict[str, Any]:
    """Pool per-set records into the bench's JSON document."""
    attempts = sum(s["attempts"] for s in sets)
    successes = sum(s["successes"] for s in sets)
    objects = sum(s["objects"] for s in sets)
    removed = sum(s["removed"] for s in sets)
    seg, vis = sum(s["segmented"] for s in sets), sum(s["visible"] for s in sets)
    cycle = sum(s["cycle_s"] for s in sets)
    perc = [x for s in sets for x in s["perception_ms"]]
    failures: Counter[str] = Counter()
    for s in sets:
        failures.update(s["failures"])
    return {
        "level": level,
        "sets": len(sets),
        "attempts": attempts,
        "successes": successes,
        "objects": objects,
        "removed": removed,
        "pr": _rate(successes, attempts),
        "or": _rate(removed, objects),
        "sr": _rate(seg, vis),
        "label_accuracy": _rate(sum(s["labels_right"] for s in sets), successes),
        "picks_per_hour": round(successes / cycle * 3600.0, 1) if cycle > 0 else 0.0,
        "perception_ms_median": round(float(np.median(perc)), 1) if perc else 0.0,
        "failures": dict(failures),
        "per_set": sets,
    }
