"""Picking episodes in the simulated cell with the paper's metrics (Table I), and the two simple baselines.

An episode (a "set") builds a seeded heap, then repeats: capture a frame, perceive, choose a suction point
with the planner, and pick it on the dashboard's path: `robot.planning.plan_pick` and its checks through
`Executor.offer`, an approval, and the `Executor` on the cell's `SimArm` / `SimGripper` (the twin moves, the
cup's bellows and tube collide with the parts, `time_scale = 0`: as fast as the physics runs), until the
bin is empty, 3 x N attempts were made, or 10 attempts in a row failed. After each pick the parts outside
the bin come to rest: those on a place tray are delivered (`SimCell.sweep_released`).

Metrics (per set, and pooled over sets):
- pr = successful picks (the executor's outcome `success`: the grip confirmed, held through the lift and
  the transfer, released at the place location) / attempts (approved plans); or = objects removed (came to
  rest on a place tray; an object knocked out of the bin does not count) / objects in the heap. A frame
  on which the planner finds nothing the executor offers is not an attempt (it is counted as
  `no_target_frame`; each refused plan under `refused`); three in a row end the episode.
- sr, per frame: over every frame captured (one per perception), N_s / N_o, where N_o counts the objects
  visible with at least `segmentation.min_area_px` pixels and N_s those whose best-IoU predicted mask has
  IoU >= 0.5 and an area within +-20 % of the true visible area.
- label_accuracy: over successful picks, the predicted label of the picked mask equals the true category.
- picks_per_hour: successes per hour of cycle time: the measured perception time, the simulated time of
  the executor's motions (the twin at the cell's speed caps) and a vacuum build-up of GRIP_S per attempt.

Planners: `seg2grasp` (the pipeline's target T and its SP_opt / NV_opt), `highest-point` (the highest
workspace point with its local normal) and `mask-centroid` (the pixel nearest the 2-D centroid of the
highest segmented mask, with its local normal). All three see the same heaps and the same frames' noise
seeds, and every approach is clamped to the arm's `robot.max_tilt_deg` (by the planner's tool rotation).

Threads: a set runs on the caller's thread, which offers and approves plans; the set's own executor thread
moves the arm (and the cell's motion thread steps the physics).
"""

from __future__ import annotations

import copy
import math
import tempfile
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import cv2
import numpy as np
import numpy.typing as npt

from core.config import CellConfig
from pipeline.memory import FailureMemory
from pipeline.metrics import segmentation_counts
from pipeline.ranking import Ranking, rank, single_point_ranking
from pipeline.result import PipelineResult, Weights
from robot.executor import Executor, Outcome
from robot.planning import PickPlan, Refusal
from sim.teaching import TEACH_SEED, teach_from_heaps

if TYPE_CHECKING:
    from sim.cell import SimCell

Planner = Literal["seg2grasp", "highest-point", "mask-centroid"]
PLANNERS: tuple[Planner, ...] = ("seg2grasp", "highest-point", "mask-centroid")
MAX_FAILS_IN_ROW = 10
MAX_EMPTY_FRAMES = 3
"""An episode also ends after this many frames in a row where the planner finds no suction point."""
GRIP_S = 0.3
"""Vacuum build-up time, seconds: the grip waits this long for the seal (decided at once in the simulated
cell), and each attempt's cycle time adds it (the simulation does not model the build-up)."""
EXECUTION_TIMEOUT_S = 600.0
"""Wall-clock limit of one executed pick (a safeguard; a pick takes seconds)."""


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
    """A baseline's suction point on one ranked frame (world coordinates), or None (seg2grasp's is the
    ranking's target and its SP_opt: `plan_attempt`).

    The baselines only consider points whose cup disc fits inside the workspace's side faces (`cfg`'s
    workspace shrunk by the wall margin and the cup radius), as the pipeline's candidates do, and with a
    `memory` they skip points within its radius of a remembered failure (the same memory for every
    planner)."""
    if planner == "seg2grasp":
        raise ValueError("seg2grasp's point is the ranking's target (plan_attempt), not a baseline's")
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


def plan_attempt(
    ex: Executor,
    ranking: Ranking,
    planner: Planner,
    cfg: CellConfig,
    memory: FailureMemory | None,
    frame_id: int,
    refusals: Counter[str],
) -> PickPlan | None:
    """The plan the executor offers for the planner's choice on one frame, or None (nothing plannable).

    seg2grasp: the ranking's target; when the planner refuses it (both checks: `Executor.offer`), the
    target is skipped and the frame ranked again (`rank(..., skipped=...)`, as an operator's skip), until
    one is offered. The baselines: their point with its normal turned to the arm's tilt limit, as a one-point
    ranking. Every refusal is counted in `refusals` by its first reason's code."""
    if planner != "seg2grasp":
        choice = choose(ranking, planner, cfg, memory)
        if choice is None:
            return None
        normal = clamp_tilt(choice.normal, cfg.robot.max_tilt_deg)
        res = ranking.result
        one = single_point_ranking(
            tuple(choice.point), tuple(normal), choice.label, source=res.source, frame_age_s=res.frame_age_s
        )
        plan = ex.offer(one, 1, frame_id)
        if isinstance(plan, Refusal):
            refusals[plan.reasons[0].split(":")[0]] += 1
            return None
        return plan
    skipped: set[int] = set()
    current = ranking
    while current.target is not None:
        plan = ex.offer(current, current.target, frame_id)
        if isinstance(plan, PickPlan):
            return plan
        refusals[plan.reasons[0].split(":")[0]] += 1
        skipped.add(current.target)
        current = rank(ranking.result, ranking.weights, memory, skipped=skipped)
    return None


def attempt_reason(out: Outcome, cell: SimCell) -> str:
    """The per-attempt reason of an executed pick: "ok", the seal's reason when the grip was not confirmed
    (`no_contact` when the ring would seal but the lip stopped short of the surface), the break rule's reason
    when the part was lost, else the executor's own code (refused, move_failed, deadline, ...)."""
    if out.success:
        return "ok"
    if out.reason.startswith("grip_not_confirmed"):
        seal = cell.gripper.last_seal
        return "no_contact" if seal is None or seal.sealed else seal.reason
    if out.reason.startswith("part_lost"):
        return cell.last_break or "lost"
    if out.kind == "refused":
        return "refused"
    return out.reason.split(":")[0]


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
        # The simulated seal is decided when the vacuum is switched on: waiting longer than the build-up of a
        # real ejector for a confirmation that cannot come would only cost wall time.
        cfg.gripper.grip_timeout_s = min(cfg.gripper.grip_timeout_s, GRIP_S)
        # The next frame must see the bin: after a failure the arm leaves the camera's view.
        cfg.executor.clear_view_after_failure = True
        pipe = Pipeline(cfg, classifier=self.classifier)
        weights = Weights.from_config(cfg.grasp)
        arm, gripper = cell.arm, cell.gripper
        arm.connect()
        gripper.connect()
        ex = Executor(arm, gripper, cfg, motion_clock=lambda: arm.state().timestamp)
        ex.start()
        objects = len(cell.remaining_objects())
        limit = 3 * objects if max_attempts is None else min(max_attempts, 3 * objects)
        attempts = successes = fails_in_row = empty_frames = frame_id = 0
        n_s = n_o = 0
        labels_right = 0
        reasons: Counter[str] = Counter()
        refusals: Counter[str] = Counter()
        perception_ms: list[float] = []
        cycle_s = 0.0
        knocked_out = 0
        memory = FailureMemory.for_cell(cfg.executor) if failure_memory else None
        try:
            while (
                cell.remaining_objects()
                and attempts < limit
                and fails_in_row < MAX_FAILS_IN_ROW
                and empty_frames < MAX_EMPTY_FRAMES
            ):
                frame = cell.render()
                frame_id += 1
                ex.new_frame(frame_id)
                tp = time.perf_counter()
                result = pipe.run(frame, frame.gt_masks if oracle_masks else None)
                if memory is not None:
                    memory.observe(result)
                ranking = rank(result, weights, memory if planner == "seg2grasp" else None)
                plan = plan_attempt(ex, ranking, planner, cfg, memory, frame_id, refusals)
                p_ms = (time.perf_counter() - tp) * 1e3
                perception_ms.append(p_ms)
                assert frame.gt_masks is not None
                s, o = segmentation_counts(frame.gt_masks, result.masks, cfg.segmentation.min_area_px)
                n_s, n_o = n_s + s, n_o + o
                cycle_s += p_ms / 1e3
                if plan is None:  # nothing to attempt: not an attempt, but it costs the perception time
                    reasons["no_target_frame"] += 1
                    empty_frames += 1
                    continue
                empty_frames = 0
                attempts += 1
                gripper.last_seal = None
                coms = cell.object_coms() if log is not None else None
                sim0 = cell.sim_time()
                if not ex.approve(plan.id, "bench").accepted or not ex.wait_idle(EXECUTION_TIMEOUT_S):
                    raise RuntimeError(f"the executor did not run plan {plan.id}: {ex.events()[-3:]}")
                out = ex.status().last_outcome
                assert out is not None and out.plan_id == plan.id
                if out.kind in ("fault", "stopped"):
                    ex.acknowledge("bench")
                reason = attempt_reason(out, cell)
                object_id = cell.seal_object(gripper.last_seal)
                _, knocked = cell.sweep_released()
                knocked_out += len(knocked)
                cycle_s += cell.sim_time() - sim0 + GRIP_S
                if memory is not None:
                    memory.record(plan.point_world, out.success, reason)
                if log is not None:
                    spec = cell.specs[object_id - 1] if object_id else None
                    log.append(
                        {
                            "attempt": attempts,
                            "reason": reason,
                            "object": spec.name if spec else None,
                            "shape": spec.shape if spec else None,
                            "mass_kg": round(spec.mass_kg, 3) if spec else None,
                            "tilt_deg": round(
                                math.degrees(math.acos(min(1.0, abs(float(plan.normal_world[2]))))), 1
                            ),
                            "tool_tilt_deg": round(plan.tilt_deg, 1),
                            "point": [round(float(x), 4) for x in plan.point_world],
                            # Where the held part's centre of mass was when the plan was run: the lever arm
                            # of its weight about the suction point (horizontal), and how far below it lay.
                            "com_offset_m": _com_offset(coms, object_id, plan.point_world),
                            "centroid_offset_m": (
                                _centroid_offset(ranking, plan) if planner == "seg2grasp" else None
                            ),
                            "com_below_m": (
                                round(float(plan.point_world[2] - coms[object_id - 1][2]), 4)
                                if coms is not None and object_id
                                else None
                            ),
                            "seal": round(gripper.last_seal.score, 3) if gripper.last_seal else None,
                            # Where a held part was lost (the plan's waypoint) and the wrench that broke it.
                            "phase": out.reason.split("during ")[1].split()[0]
                            if "during " in out.reason
                            else None,
                            "break_wrench": (
                                [round(float(x), 3) for x in cell.last_break_wrench]
                                if reason == cell.last_break and cell.last_break_wrench is not None
                                else None
                            ),
                            "break_contacts": cell.last_break_contacts if reason == cell.last_break else None,
                            "knocked_out": len(knocked),
                            # What perception knew of the target at plan time (seg2grasp only): the share of
                            # its border under a higher neighbour, of the band around it taken by a neighbour
                            # above its top (0 when `max_overhang` is off) and its gap to the walls (None when
                            # `wall_clearance_m` is off).
                            **_target_context(ranking, plan, planner),
                        }
                    )
                if out.success:
                    successes += 1
                    fails_in_row = 0
                    labels_right += int(object_id > 0 and plan.category == cell.specs[object_id - 1].category)
                else:
                    fails_in_row += 1
                    reasons[reason] += 1
        finally:
            ex.close()
            pipe.close()
            cell.close()
        removed = len(set(cell.delivered))  # came to rest on a place tray; knocked out of the bin is not
        return {
            "seed": seed,
            "level": level,
            "planner": planner,
            "bin": bin,
            "camera_height": cell.camera_height,
            "cup": cell.cup.name,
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
            "refused": dict(refusals),
            "knocked_out": knocked_out,
            "cycle_s": round(cycle_s, 2),
            "perception_ms": [round(x, 1) for x in perception_ms],
            "wall_s": round(time.perf_counter() - t0, 2),
        }

    def close(self) -> None:
        self._tmp.cleanup()


def _com_offset(coms: Any, object_id: int, point: Any) -> float | None:
    """Horizontal distance (m) from a suction point to object `object_id`'s centre of mass in `coms`
    (`SimCell.object_coms`), None without one."""
    if coms is None or not object_id:
        return None
    return round(float(np.linalg.norm(np.asarray(point)[:2] - coms[object_id - 1][:2])), 4)


def _centroid_offset(ranking: Ranking, plan: PickPlan) -> float | None:
    """Horizontal distance (m) from the plan's point to its object's centroid as the frame showed it
    (Alg. 1's C_T), None when the ranking does not hold the plan's object."""
    obj = next((o for o in ranking.objects if o.id == plan.object_id), None)
    if obj is None:
        return None
    return round(float(np.linalg.norm(plan.point_world[:2] - obj.centroid[:2])), 4)


def _target_context(ranking: Ranking, plan: PickPlan, planner: Planner) -> dict[str, float | None]:
    o = ranking.result.object(plan.object_id) if planner == "seg2grasp" else None
    if o is None:
        return {"occluded": None, "overhang": None, "wall_gap_m": None}
    gap = None if math.isinf(o.wall_gap_m) else round(float(o.wall_gap_m), 4)
    return {
        "occluded": round(float(o.occluded), 3),
        "overhang": round(float(o.overhang), 3),
        "wall_gap_m": gap,
    }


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
