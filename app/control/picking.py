"""Picking: offering plans to the executor, approvals (by an operator or automatic), skips and outcomes.

The executor (`robot.executor.Executor`) owns the pick; this part of the controller decides what to offer
it and when: a plan for the ranking's target of the current frame (`offer`), approved at once in the
automatic modes (`manual`, `automatic`, approve-by-`exception` when the score or the label confidence is
low), or, on a replayed frame, only the executor's `preview` (a dry run that nobody can approve). When a
pick ends, its `Outcome` goes into the statistics and, for the outcomes that say something about the
suction point, into the failure memory.

Thread: controller thread only.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from app.control.commands import Mode, Reply
from app.control.recordings import Recordings
from app.control.stats import PickStats
from app.events import EventBus
from core.config import ExecutorConfig
from pipeline.memory import FailureMemory
from pipeline.ranking import Ranking
from robot.executor import Executor, Outcome
from robot.planning import PickPlan

MEMORY_KINDS = ("success", "grasp")
"""Outcomes that the failure memory learns from (a stop, a fault or a refusal says nothing of the point)."""
DRY_RUN = "replay is a dry run: plans on replayed frames are shown, never executed"


class Picking:
    """Offers, approvals, skips and outcomes (see the module docstring)."""

    def __init__(
        self,
        cfg: ExecutorConfig,
        executor: Executor,
        stats: PickStats,
        memory: FailureMemory,
        recordings: Recordings,
        bus: EventBus,
    ) -> None:
        self.cfg = cfg
        self.executor = executor
        self.stats = stats
        self.memory = memory
        self.recordings = recordings
        self.bus = bus
        self.mode: Mode = cfg.mode
        self.refusal: str | None = None
        """Why no plan is offered for the current target, or None."""
        self.dry_run_plan: PickPlan | None = None
        """On a replayed frame: what the executor would plan (never offered)."""
        self.camera_lost: str | None = None
        """Set by the controller while the cell's camera does not deliver (why): nothing is offered and no
        approval is accepted (CAMERA LOST)."""
        self.paused: Callable[[], str | None] = lambda: None
        """Set by the controller: why picking pauses (the calibration runs), or None."""

    def plan_for(self, frame_id: int, replaying: bool) -> PickPlan | None:
        """The plan shown for frame `frame_id`: the offered one, or the dry run's preview."""
        if replaying:
            return self.dry_run_plan
        offered = self.executor.status().offered
        if offered is None or offered.kind != "pick":  # a move is the Calibrate tab's to show
            return None
        return offered if offered.frame_id == frame_id else None

    def offer(self, ranking: Ranking | None, frame_id: int, replaying: bool) -> None:
        """Offer a plan for the ranking's target (a preview on a replayed frame)."""
        self.refusal, self.dry_run_plan = None, None
        if self.camera_lost is not None:
            self.refusal = f"CAMERA LOST: {self.camera_lost}"
            return
        if (why := self.paused()) is not None:
            self.refusal = why
            return
        if ranking is None or ranking.target is None:
            return
        if replaying:
            out = self.executor.preview(ranking, ranking.target, frame_id)
            if isinstance(out, PickPlan):
                self.dry_run_plan = out
                self.refusal = DRY_RUN
            else:
                self.refusal = out.reason
            return
        out = self.executor.offer(ranking, ranking.target, frame_id)
        if isinstance(out, PickPlan):
            doc = {"plan_id": out.id, "object_id": out.object_id, "expires_at": out.expires_at}
            self.recordings.log("plan", frame_id=frame_id, waypoints=len(out.waypoints), **doc)
            self.bus.publish("plan", frame_id=frame_id, waypoints=len(out.waypoints), **doc)
            self.maybe_auto_approve(ranking)
        else:
            self.refusal = out.reason
            self.recordings.log("refusal", frame_id=frame_id, object_id=ranking.target, reason=out.reason)
            self.bus.publish("refusal", frame_id=frame_id, object_id=ranking.target, reason=out.reason)

    def reoffer_if_changed(self, ranking: Ranking | None, frame_id: int, replaying: bool) -> None:
        """After a re-rank: offer again when the target or its suction point moved."""
        plan = self.plan_for(frame_id, replaying)
        o = ranking.object(ranking.target) if ranking is not None else None
        if plan is not None and o is not None and o.id == plan.object_id and o.pickable:
            if np.allclose(plan.point_world, o.point()[0], atol=1e-6):
                return
        self.offer(ranking, frame_id, replaying)

    def maybe_auto_approve(self, ranking: Ranking) -> None:
        plan = self.executor.status().offered
        if plan is None or self.mode == "manual":
            return
        if self.mode == "exception":
            o = ranking.object(plan.object_id)
            score = (o.score(ranking.weights) or 0.0) if o is not None else 0.0
            conf = o.label_confidence if o is not None else 0.0
            if score < self.cfg.exception_min_score or conf < self.cfg.exception_min_confidence:
                why = f"score {score:.2f}, confidence {conf:.2f} below the thresholds: an operator decides"
                self.bus.publish("exception", plan_id=plan.id, reason=why)
                return
        self.approve(plan.id, "auto")

    def approve(self, plan_id: str, who: str) -> Reply:
        if self.dry_run_plan is not None and plan_id == self.dry_run_plan.id:
            return Reply(409, f"approval refused: {DRY_RUN}")
        if self.camera_lost is not None:
            return Reply(409, f"approval refused: CAMERA LOST: {self.camera_lost}")
        if (why := self.paused()) is not None:
            return Reply(409, f"approval refused: {why}")
        offered = self.executor.status().offered
        if offered is not None and offered.id == plan_id and offered.kind != "pick":
            return Reply(409, f"approval refused: plan {plan_id} is a move: approve it in the Calibrate tab")
        d = self.executor.approve(plan_id, who)
        entry = {"plan_id": plan_id, "who": who, "accepted": d.accepted, "reason": d.reason}
        self.recordings.log("approval", **entry)
        self.bus.publish("approval", **entry)
        if not d.accepted:
            return Reply(409, f"approval refused: {d.reason}")
        self.stats.attempted()
        return Reply(202, "approved", {"plan_id": plan_id})

    def reject(self, plan_id: str, who: str) -> tuple[Reply, int | None]:
        """Withdraw the offered plan; returns the reply and the object to skip (None when refused)."""
        plan = self.executor.status().offered
        d = self.executor.reject(plan_id, who)
        if not d.accepted:
            return Reply(409, f"reject refused: {d.reason}"), None
        return Reply(200, "skipped"), plan.object_id if plan is not None else None

    def finished(self, out: Outcome, recording_frame: int | None) -> None:
        """An approved pick ended: statistics, failure memory, the recording and the event stream."""
        if out.kind in MEMORY_KINDS:
            self.memory.record(out.point_world, out.success, out.reason)
        row = self.stats.finished(out, recording_frame)
        self.recordings.log("outcome", **out.to_json())
        self.bus.publish("outcome", **row, success=out.success)
