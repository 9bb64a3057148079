"""The pick executor: the only code that moves the arm, and the single owner of the state of a pick.

States (see docs/robot.md for the transition table): idle, planned, approved, moving (depart, above,
approach, final approach), gripping, lifting, transferring (transfer and the descent to the place
location), releasing (release and retreat), done, failed (a pick that
did not succeed: grip not confirmed, part lost, refused at execution), fault (the arm or the link failed:
protective or emergency stop, lost link, missed deadline; a person acknowledges), stopped (an operator's
stop; acknowledged likewise).

Threads: one executor thread (`start()`) owns the arm's motion methods and the gripper; it consumes the
command queue that `approve()` feeds, polls the arm while it moves, and is the only thread that calls
subscribers. Every other public method may be called from any thread (the dashboard's request handlers,
viser callbacks, the bench): they take `_lock` briefly and never wait for the arm. `stop()` sets an event
that the executor thread polls every `POLL_S` while it moves, so motion stops within one poll.

An approval names a plan id, is used once, and is refused when the plan is not the offered one, is older
than the newest frame (`new_frame`), or has passed `expires_at` (`executor.approval_ttl_s`). The plan's
frame must be this cell's (`_frame_problem`): from the live camera the configuration names
(`robot.devices.camera_source`: a plan on a simulated, replayed or played-back frame is refused unless that
is the configured camera), no older than `camera.max_frame_age_s` when perception started on it, and the
camera must still be delivering (`Camera.health()`; while it is lost an offered plan is withdrawn). That is
checked when the plan is offered, at approval and just before motion, with the approved plan re-checked
against the arm (`check_plan`). Each move's deadline is its planned duration x 1.5
+ 1 s; past it the executor stops the arm and faults.

What the rest of the application reads, it reads from here (nobody mirrors it): `status()` (the state,
the offered and the current plan, whether a pick is executing, the last outcome), the typed events
(`Event`; a pick's end carries its `Outcome`), and `preview()` (what planning would give for an object,
without offering anything). An offered plan that nobody decides on within `executor.approval_ttl_s` is
withdrawn by the executor thread itself (event reason `expired: ...`), so the application can offer a
fresh one.
"""

from __future__ import annotations

import itertools
import logging
import queue
import threading
import time
import typing
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from core.config import CellConfig
from pipeline.ranking import Ranking
from robot import kinematics
from robot.devices import camera_source
from robot.interfaces import Arm, Camera, DeviceError, GripperState, Joints, VacuumGripper
from robot.planning import (
    IK_MATCH_TOL_RAD,
    PickPlan,
    Refusal,
    Waypoint,
    check_plan,
    plan_hover,
    plan_move,
    plan_pick,
)

log = logging.getLogger(__name__)

State = Literal[
    "idle",
    "planned",
    "approved",
    "moving",
    "gripping",
    "lifting",
    "transferring",
    "releasing",
    "done",
    "failed",
    "fault",
    "stopped",
]
STATES: tuple[State, ...] = typing.get_args(State)
BUSY: frozenset[str] = frozenset({"approved", "moving", "gripping", "lifting", "transferring", "releasing"})
"""States in which a pick is executing (or about to)."""
PHASE: dict[str, State] = {
    "depart": "moving",
    "above": "moving",
    "approach": "moving",
    "contact": "moving",
    "withdraw": "lifting",
    "lift": "lifting",
    "transfer": "transferring",
    "place": "transferring",
    "retreat": "releasing",
    "move": "moving",
}
"""The state the executor is in during each waypoint's motion."""
POLL_S = 0.01
"""Polling period of the arm and gripper during motion."""
MAX_EVENTS = 10_000
"""The executor keeps this many recent events in memory (subscribers such as recordings keep them all)."""


@dataclass(frozen=True)
class Decision:
    """The answer to approve / reject / acknowledge."""

    accepted: bool
    reason: str


OutcomeKind = Literal["success", "grasp", "refused", "failed", "stopped", "fault"]
GRASP_REASONS = ("grip_not_confirmed", "part_lost")
"""Failure reasons that say something about the suction point (the seal did not form, the part slipped or
dropped): kind "grasp". A release that was not confirmed, a refusal, a stop or a fault says nothing about
it."""


@dataclass(frozen=True)
class Outcome:
    """How one approved pick ended."""

    plan_id: str
    object_id: int
    frame_id: int
    label: str
    score: float
    point_world: tuple[float, float, float]
    kind: OutcomeKind
    reason: str
    """"success", or the failure reason in words (`grip_not_confirmed: ...`, `part_lost: ...`)."""
    started: float
    """The executor's clock at approval."""
    finished: float

    @property
    def success(self) -> bool:
        return self.kind == "success"

    @property
    def duration_s(self) -> float:
        return self.finished - self.started

    def to_json(self) -> dict[str, Any]:
        return {
            "plan_id": self.plan_id,
            "object_id": self.object_id,
            "frame_id": self.frame_id,
            "label": self.label,
            "score": round(self.score, 5),
            "point": [round(x, 5) for x in self.point_world],
            "outcome": self.kind,
            "success": self.success,
            "reason": self.reason,
            "started": self.started,
            "finished": self.finished,
            "duration_s": round(self.duration_s, 3),
        }


@dataclass(frozen=True)
class ExecutorStatus:
    """A consistent snapshot of the executor (`Executor.status()`)."""

    state: State
    busy: bool
    """A pick is executing (or approved and about to)."""
    offered: PickPlan | None
    """The plan waiting for an approval."""
    current: PickPlan | None
    """The plan being executed, or the last one executed."""
    latest_frame: int | None
    stop_requested: bool
    last_outcome: Outcome | None


@dataclass(frozen=True)
class Event:
    """One transition (or progress step) of the executor."""

    seq: int
    """1, 2, 3, ... in order; `events(since=seq)` returns the later ones."""
    timestamp: float
    """The executor's clock."""
    state: str
    reason: str
    plan_id: str | None
    who: str
    """Who caused it: an operator's name, "executor", "arm"."""
    data: dict[str, Any] = field(default_factory=dict)
    outcome: Outcome | None = None
    """Set on the event that ends an approved pick (done, failed, fault, stopped)."""

    def to_json(self) -> dict[str, Any]:
        return {
            "seq": self.seq,
            "timestamp": self.timestamp,
            "state": self.state,
            "reason": self.reason,
            "plan_id": self.plan_id,
            "who": self.who,
            "data": self.data,
            "outcome": self.outcome.to_json() if self.outcome is not None else None,
        }


class _Abort(Exception):
    """Ends a pick early: `state` is failed, fault or stopped."""

    def __init__(self, state: State, reason: str) -> None:
        super().__init__(reason)
        self.state: State = state
        self.reason = reason


class Executor:
    """Plans, approvals and the execution of one pick at a time (see the module docstring for threads)."""

    def __init__(
        self,
        arm: Arm,
        gripper: VacuumGripper,
        cfg: CellConfig,
        clock: Callable[[], float] = time.time,
        motion_clock: Callable[[], float] = time.monotonic,
        camera: Camera | None = None,
    ) -> None:
        """`clock`: the time of events, plans and approvals. `motion_clock`: the time each move's deadline is
        measured on (seconds; default the wall's monotonic clock); a simulated arm that runs faster or slower
        than real time passes its own motion time (`SimArm.state().timestamp`), so a loaded machine does not
        miss deadlines that the simulated arm keeps. `camera`: the cell's camera, whose `health()` must be ok
        for a plan to be offered, approved or executed (None: not watched)."""
        self.arm = arm
        self.gripper = gripper
        self.cfg = cfg
        self.camera = camera
        self.live_source = camera_source(cfg)
        """The `Frame.meta["source"]` of this cell's camera: only plans on its frames are executed."""
        self.clock = clock
        self.motion_clock = motion_clock
        self._lock = threading.RLock()
        self._state: State = "idle"
        self._offered: PickPlan | None = None
        self._current: PickPlan | None = None
        self._offered_ids: set[str] = set()
        self._used_ids: set[str] = set()
        """Plans that can no longer be approved: approved, rejected, replaced, superseded or expired."""
        self._decided_ids: set[str] = set()
        """Plans an approval or a rejection used."""
        self._plan_frames: dict[str, int] = {}
        """Frame of every offered plan (the last MAX_EVENTS), to say which scene a stale plan was for."""
        self._approved_at: dict[str, float] = {}
        self._last_outcome: Outcome | None = None
        self._latest_frame: int | None = None
        self._events: list[Event] = []
        self._seq = itertools.count(1)
        self._subscribers: list[Callable[[Event], None]] = []
        self._outbox: queue.SimpleQueue[Event] = queue.SimpleQueue()
        self._commands: queue.SimpleQueue[tuple[str, PickPlan | None]] = queue.SimpleQueue()
        self._stop_request = threading.Event()
        self._idle = threading.Event()
        self._idle.set()
        self._thread: threading.Thread | None = None
        self._closing = False

    # ----------------------------------------------------------------- lifecycle (any thread)

    def start(self) -> None:
        """Start the executor thread."""
        if self._thread is not None:
            return
        self._closing = False
        self._thread = threading.Thread(target=self._run, name="executor", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Stop any motion and end the executor thread (waits for it)."""
        if self._thread is None:
            return
        self._closing = True
        self._stop_request.set()
        self._commands.put(("close", None))
        self._thread.join(timeout=10.0)
        self._thread = None

    def __enter__(self) -> Executor:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def subscribe(self, fn: Callable[[Event], None]) -> None:
        """Call `fn(event)` for every later event; called from the executor thread, so keep it short."""
        with self._lock:
            self._subscribers.append(fn)

    # ----------------------------------------------------------------- queries (any thread)

    @property
    def state(self) -> State:
        return self._state

    def status(self) -> ExecutorStatus:
        """State, plans and the last outcome, read together under the lock."""
        with self._lock:
            return ExecutorStatus(
                state=self._state,
                busy=self._state in BUSY,
                offered=self._offered,
                current=self._current,
                latest_frame=self._latest_frame,
                stop_requested=self._stop_request.is_set(),
                last_outcome=self._last_outcome,
            )

    def events(self, since: int = 0) -> list[Event]:
        """Every event with `seq > since`, oldest first."""
        with self._lock:
            if since <= 0:
                return list(self._events)
            return [e for e in self._events if e.seq > since]

    def wait_idle(self, timeout: float) -> bool:
        """Wait until no pick is executing (state not in BUSY and the queue drained); False on timeout."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self._idle.wait(timeout=min(0.05, max(0.0, end - time.monotonic()))):
                with self._lock:
                    if self._state not in BUSY:
                        return True
        return False

    # ----------------------------------------------------------------- operator API (any thread)

    def preview(self, ranking: Ranking, object_id: int, frame_id: int) -> PickPlan | Refusal:
        """What planning gives for `object_id` from the arm's joints now (both checks), without offering it:
        an inspection for the GUI. Nothing changes and no event is emitted. Any thread."""
        try:
            q_now = np.asarray(self.arm.state().q, float)
            plan = plan_pick(ranking, object_id, frame_id, self.cfg, q_now, self.clock)
            if isinstance(plan, PickPlan):
                reasons = check_plan(plan, self.arm, self.cfg)
                if reasons:
                    plan = Refusal(reasons, object_id, frame_id, plan_id=plan.id)
        except DeviceError as e:
            plan = Refusal([f"device: {e}"], object_id, frame_id)
        return plan

    def offer(self, ranking: Ranking, object_id: int, frame_id: int) -> PickPlan | Refusal:
        """Plan the pick of `object_id` in frame `frame_id` and check it against the arm now.

        A plan that passes becomes the offered plan (replacing an older one); otherwise a Refusal with
        readable reasons. Refused while a pick executes or a fault/stop waits for acknowledgement.
        """
        with self._lock:
            if self._state in BUSY:
                plan_id = self._current.id if self._current else None
                return Refusal([f"busy: pick {plan_id} is executing"], object_id, frame_id)
            if self._state in ("fault", "stopped"):
                return Refusal([f"{self._state}: acknowledge first"], object_id, frame_id)
            if self._latest_frame is not None and frame_id < self._latest_frame:
                return Refusal(
                    [f"stale_frame: frame {frame_id} is older than frame {self._latest_frame}"],
                    object_id,
                    frame_id,
                )
        if ranking.result.source == "replay":
            # A recording shows the bin as it was, not as it is: what is planned on it is never executed.
            return Refusal(
                ["dry_run: the frame is replayed from a recording; preview it instead"], object_id, frame_id
            )
        plan = self.preview(ranking, object_id, frame_id)
        if isinstance(plan, PickPlan) and (problem := self._frame_problem(plan)):
            plan = Refusal([problem], object_id, frame_id, plan_id=plan.id)
        return self._offer_checked(plan, object_id, frame_id)

    def offer_move(self, pose: Any, label: str, q_target: Any = None) -> PickPlan | Refusal:
        """Plan a move of the TCP to `pose` (base frame, (6,)) with no part (`robot.planning.plan_move`: a
        calibration pose, the way home), check it against the arm now as a pick's plan is checked, and offer
        it like a pick's: it moves only once approved, and is checked again just before motion. Any thread."""
        return self._offer_planned(
            label,
            lambda q_now, frame_id: plan_move(pose, label, frame_id, self.cfg, q_now, self.clock, q_target),
        )

    def offer_hover(self, point_world: Any, height_m: float) -> PickPlan | Refusal:
        """Plan and offer, as `offer_move` does, the move that holds the TCP `height_m` above a point of the
        world (`robot.planning.plan_hover`: the check of a calibration). Any thread."""
        return self._offer_planned(
            "hover",
            lambda q_now, frame_id: plan_hover(point_world, height_m, frame_id, self.cfg, q_now, self.clock),
        )

    def _offer_planned(
        self, label: str, make: Callable[[Joints, int], PickPlan | Refusal]
    ) -> PickPlan | Refusal:
        """A move plan made by `make(q_now, frame_id)`, checked against the arm now and offered."""
        frame_id = self._latest_frame or 0
        with self._lock:
            if self._state in BUSY:
                return Refusal(
                    [f"busy: plan {self._current.id if self._current else None} is executing"], 0, 0
                )
            if self._state in ("fault", "stopped"):
                return Refusal([f"{self._state}: acknowledge first"], 0, frame_id)
        try:
            q_now = np.asarray(self.arm.state().q, float)
            plan = make(q_now, frame_id)
            if isinstance(plan, PickPlan):
                reasons = check_plan(plan, self.arm, self.cfg)
                if reasons:
                    plan = Refusal([f"{r} ({label})" for r in reasons], 0, frame_id, plan_id=plan.id)
        except DeviceError as e:
            plan = Refusal([f"device: {e}"], 0, frame_id)
        return self._offer_checked(plan, 0, frame_id)

    def _offer_checked(self, plan: PickPlan | Refusal, object_id: int, frame_id: int) -> PickPlan | Refusal:
        """Make a checked plan the offered one (or report the refusal). Any thread."""
        with self._lock:
            if isinstance(plan, Refusal):
                self._emit(self._state, "refused: " + plan.reason, plan.plan_id, "executor", plan.to_json())
                return plan
            if self._state in BUSY or self._state in ("fault", "stopped"):
                return Refusal(
                    [f"{self._state}: the executor changed state while planning"], object_id, frame_id
                )
            if self._latest_frame is not None and frame_id < self._latest_frame:
                return Refusal(
                    [f"stale_frame: frame {self._latest_frame} arrived while planning"], object_id, frame_id
                )
            self._latest_frame = frame_id if self._latest_frame is None else max(self._latest_frame, frame_id)
            old = self._offered
            if old is not None:
                self._used_ids.add(old.id)
            self._offered = plan
            self._offered_ids.add(plan.id)
            self._plan_frames[plan.id] = plan.frame_id
            if len(self._plan_frames) > MAX_EVENTS:
                del self._plan_frames[next(iter(self._plan_frames))]
            reason = "offered" if old is None else f"offered (replaces {old.id})"
            self._set("planned", reason, plan.id, "executor", {"plan": plan.to_json()})
            return plan

    def new_frame(self, frame_id: int) -> None:
        """A newer scene arrived: plans of older frames can no longer be approved."""
        with self._lock:
            if self._latest_frame is None or frame_id > self._latest_frame:
                self._latest_frame = frame_id
            old = self._offered
            if old is not None and old.frame_id < frame_id:
                self._offered = None
                self._used_ids.add(old.id)
                if self._state == "planned":
                    self._set(
                        "idle", f"superseded: frame {frame_id} replaced the plan's scene", old.id, "executor"
                    )

    def approve(self, plan_id: str, who: str) -> Decision:
        """Approve the offered plan `plan_id` for execution; exactly one approval of a plan can succeed."""
        with self._lock:
            reason = self._approval_problem(plan_id)
            if reason:
                self._emit(self._state, f"approval refused: {reason}", plan_id, who)
                return Decision(False, reason)
            plan = self._offered
            assert plan is not None
            self._used_ids.add(plan_id)
            self._decided_ids.add(plan_id)
            self._offered = None
            self._current = plan
            self._approved_at[plan_id] = self.clock()
            self._idle.clear()
            self._set("approved", "approved", plan_id, who)
            self._commands.put(("execute", plan))
            return Decision(True, "approved")

    def reject(self, plan_id: str, who: str) -> Decision:
        """Withdraw the offered plan `plan_id`."""
        with self._lock:
            plan = self._offered
            if plan is None or plan.id != plan_id:
                reason = f"not_offered: plan {plan_id} is not the offered plan"
                return Decision(False, reason)
            self._offered = None
            self._used_ids.add(plan_id)
            self._decided_ids.add(plan_id)
            self._set("idle", "rejected", plan_id, who)
            return Decision(True, "rejected")

    def withdraw(self, reason: str, who: str = "executor") -> None:
        """Withdraw the offered plan, if any, without a decision on it (event reason `withdrawn: <reason>`):
        the scene it was made for can no longer be trusted (the camera was lost)."""
        with self._lock:
            plan = self._offered
            if plan is None:
                return
            self._offered = None
            self._used_ids.add(plan.id)
            if self._state == "planned":
                self._set("idle", f"withdrawn: {reason}", plan.id, who)

    def stop(self, who: str) -> None:
        """Stop now: any motion is interrupted within one poll, the offered plan is withdrawn, and the
        executor stays `stopped` until acknowledged. The vacuum stays as it is (a held part stays held)."""
        with self._lock:
            self._stop_request.set()
            if self._offered is not None:
                self._used_ids.add(self._offered.id)
                self._offered = None
            if self._state not in BUSY and self._state != "fault":
                self._set("stopped", "stop requested", None, who)
            else:
                self._emit(self._state, "stop requested", self._current.id if self._current else None, who)

    def acknowledge(self, who: str) -> Decision:
        """A person looked: clear fault/stopped back to idle. Refused while a protective or emergency stop
        is active or the link is down (the application never unlocks a protective stop itself)."""
        with self._lock:
            if self._state not in ("fault", "stopped"):
                return Decision(False, f"nothing to acknowledge (state {self._state})")
            try:
                st = self.arm.state()
            except DeviceError as e:
                return Decision(False, f"arm: {e}")
            if st.emergency_stop:
                return Decision(False, "emergency stop engaged: release it at the robot first")
            if st.protective_stop or st.safety_mode == 3:
                return Decision(False, "protective stop active: a person must unlock it at the robot first")
            if st.link != "up":
                return Decision(False, f"arm link is {st.link}")
            self._stop_request.clear()
            self._set("idle", "acknowledged", None, who)
            return Decision(True, "acknowledged")

    # ----------------------------------------------------------------- internals

    def _approval_problem(self, plan_id: str) -> str:
        """Why `plan_id` cannot be approved now ('' when it can). Caller holds the lock."""
        if plan_id in self._decided_ids:
            return f"reused: plan {plan_id} was already approved or rejected"
        made_for = self._plan_frames.get(plan_id)
        if made_for is not None and self._latest_frame is not None and made_for < self._latest_frame:
            return (
                f"stale: plan {plan_id} was made for frame {made_for}, the scene is now frame "
                f"{self._latest_frame}"
            )
        if plan_id in self._used_ids:
            return f"reused: plan {plan_id} was replaced by a newer plan"
        if plan_id not in self._offered_ids:
            return f"foreign: no plan {plan_id} was offered"
        plan = self._offered
        if plan is None or plan.id != plan_id:
            return f"not_offered: plan {plan_id} is not the offered plan"
        if self.clock() > plan.expires_at:
            return f"expired: plan {plan_id} expired"
        if self._state != "planned":
            return f"state: cannot approve in state {self._state}"
        if self._stop_request.is_set():
            return "stopped: acknowledge first"
        return self._frame_problem(plan)

    def _frame_problem(self, plan: PickPlan) -> str:
        """Why `plan`'s frame may not be acted on ('' when it may): it must come from this cell's live camera,
        have been fresh when perceived, and the camera must still be delivering. A move (no part, no frame:
        `offer_move`) has no frame to check. Any thread."""
        if plan.kind != "pick":
            return ""
        if plan.frame_source != self.live_source:
            source = repr(plan.frame_source) if plan.frame_source else "an unknown source"
            return (
                f"not_live: the plan's frame came from {source}, not from this cell's camera "
                f"(camera.backend {self.live_source!r})"
            )
        limit = self.cfg.camera.max_frame_age_s
        age = plan.frame_age_s
        if age is None or not 0.0 <= age <= limit:
            said = (
                "does not say when it was received" if age is None else f"was {age:.2f} s old when perceived"
            )
            return f"stale_frame: the plan's frame {said} (camera.max_frame_age_s = {limit:g} s)"
        if self.camera is not None:
            h = self.camera.health()
            if h.status != "ok":
                return f"camera_lost: the camera is {h.status}" + (f" ({h.reason})" if h.reason else "")
        return ""

    def _emit(
        self,
        state: str,
        reason: str,
        plan_id: str | None,
        who: str,
        data: dict | None = None,
        outcome: Outcome | None = None,
    ) -> Event:
        with self._lock:
            ev = Event(next(self._seq), self.clock(), state, reason, plan_id, who, data or {}, outcome)
            self._events.append(ev)
            if len(self._events) > MAX_EVENTS:
                del self._events[: len(self._events) - MAX_EVENTS]
            self._outbox.put(ev)
        if self._thread is None:
            self._deliver()
        return ev

    def _set(
        self,
        state: State,
        reason: str,
        plan_id: str | None,
        who: str,
        data: dict | None = None,
        outcome: Outcome | None = None,
    ) -> None:
        with self._lock:
            self._state = state
            self._emit(state, reason, plan_id, who, data, outcome)

    def _deliver(self) -> None:
        """Hand queued events to the subscribers (executor thread, or the caller before start())."""
        while True:
            try:
                ev = self._outbox.get_nowait()
            except queue.Empty:
                return
            for fn in list(self._subscribers):
                try:
                    fn(ev)
                except Exception:  # a subscriber's bug must not stop the arm's owner
                    log.exception("executor subscriber failed")

    def _run(self) -> None:
        """The executor thread."""
        while not self._closing:
            self._deliver()
            try:
                cmd, plan = self._commands.get(timeout=0.05)
            except queue.Empty:
                try:
                    self._watch_idle()
                except Exception:
                    log.exception("executor: watching the arm failed")
                continue
            if cmd == "close":
                break
            if cmd == "execute" and plan is not None:
                try:
                    self._execute(plan)
                except Exception as e:  # a bug in a backend must not leave the executor "moving" forever
                    log.exception("executor: pick %s failed unexpectedly", plan.id)
                    self._abort(plan, _Abort("fault", f"internal: {type(e).__name__}: {e}"))
                finally:
                    self._idle.set()
        try:
            self.arm.stop()
        except DeviceError:
            pass
        self._deliver()

    def _watch_idle(self) -> None:
        """Between picks: withdraw an offered plan that expired; report a protective / emergency stop or a
        lost link as a fault."""
        with self._lock:
            plan = self._offered
            if plan is not None and self._state == "planned" and self.clock() > plan.expires_at:
                self._offered = None
                self._used_ids.add(plan.id)
                self._set("idle", f"expired: plan {plan.id} was not approved in time", plan.id, "executor")
            elif plan is not None and self._state == "planned" and self.camera is not None:
                h = self.camera.health()
                if h.status != "ok":
                    self.withdraw(f"the camera is {h.status}" + (f" ({h.reason})" if h.reason else ""))
        if self._state in ("fault",):
            return
        try:
            st = self.arm.state()
        except DeviceError:
            return
        reason = ""
        if st.emergency_stop:
            reason = "emergency_stop"
        elif st.protective_stop:
            reason = "protective_stop"
        elif st.link == "down":
            reason = "link_down"
        if reason:
            with self._lock:
                if self._state not in BUSY and self._state != "fault":
                    if self._offered is not None:
                        self._used_ids.add(self._offered.id)
                        self._offered = None
                    self._set("fault", reason, None, "arm")

    def _execute(self, plan: PickPlan) -> None:
        """Run one approved pick (executor thread)."""
        try:
            if self._stop_request.is_set():
                raise _Abort("stopped", "stop requested before motion")
            if problem := self._frame_problem(plan):
                raise _Abort("failed", "refused at execution: " + problem)
            reasons = check_plan(plan, self.arm, self.cfg)
            if reasons:
                raise _Abort("failed", "refused at execution: " + "; ".join(reasons))
            if plan.kind == "pick" and not self.gripper.state().active:
                self.gripper.activate()
            holding = False
            for w in plan.waypoints:
                self._set(PHASE[w.name], w.name, plan.id, "executor", {"waypoint": w.name})
                self._move(plan, w, watch_part=holding)
                if w.name == "contact":
                    self._set("gripping", "grip", plan.id, "executor")
                    self._grip(plan)
                    holding = True
                elif w.name == "place":
                    holding = False
                    self._set("releasing", "release", plan.id, "executor")
                    self._release(plan)
            tcp = np.asarray(self.arm.state().tcp_pose, float)
            err = float(np.linalg.norm(tcp[:3] - plan.waypoints[-1].pose[:3]))
            outcome = self._outcome(plan, "success", "success")
            self._set("done", "success", plan.id, "executor", {"final_error_m": err}, outcome)
        except _Abort as a:
            self._abort(plan, a)
        except DeviceError as e:
            self._abort(plan, _Abort("fault", self._safety_reason() or f"device: {e}"))

    def _abort(self, plan: PickPlan, a: _Abort) -> None:
        if a.state != "failed":
            try:
                self.arm.stop()
            except DeviceError:
                pass
            except Exception:
                log.exception("executor: arm.stop() failed")
        with self._lock:
            state = "stopped" if self._stop_request.is_set() and a.state != "fault" else a.state
            if state == "failed":
                kind: OutcomeKind = "grasp" if a.reason.startswith(GRASP_REASONS) else "failed"
                if a.reason.startswith("refused at execution"):
                    kind = "refused"
            else:
                kind = state  # type: ignore[assignment]
            outcome = self._outcome(plan, kind, a.reason)
            self._set(state, a.reason, plan.id, "executor", {"reason": a.reason}, outcome)

    def _outcome(self, plan: PickPlan, kind: OutcomeKind, reason: str) -> Outcome:
        """The outcome of `plan`, remembered as the last one (executor thread)."""
        now = self.clock()
        out = Outcome(
            plan_id=plan.id,
            object_id=plan.object_id,
            frame_id=plan.frame_id,
            label=plan.category,
            score=plan.score,
            point_world=tuple(float(x) for x in plan.point_world),  # type: ignore[arg-type]
            kind=kind,
            reason=reason,
            started=self._approved_at.pop(plan.id, now),
            finished=now,
        )
        with self._lock:
            self._last_outcome = out
        return out

    def _safety_reason(self) -> str:
        """After a device error: the safety event behind it, if the arm reports one within 0.1 s."""
        for _ in range(2):
            try:
                self._check_arm()
            except _Abort as a:
                return a.reason
            except DeviceError:
                return ""
            time.sleep(0.1)
        return ""

    def _check_arm(self) -> None:
        st = self.arm.state()
        if st.link != "up":
            # A protective stop also ends the controller's program; its safety bits may arrive a little
            # later on the other stream, so look again before calling it a link problem.
            time.sleep(0.1)
            st = self.arm.state()
        if st.emergency_stop:
            raise _Abort("fault", "emergency_stop")
        if st.protective_stop or st.safety_mode == 3:
            raise _Abort("fault", "protective_stop")
        if st.link == "down":
            raise _Abort("fault", "link_down: lost the arm's controller")
        if st.link != "up":
            raise _Abort("fault", f"link_{st.link}: the controller cannot take commands")

    def _move(self, plan: PickPlan, w: Waypoint, watch_part: bool) -> None:
        """Start one waypoint's motion and supervise it until it arrives (executor thread)."""
        rc = self.cfg.robot
        if w.motion == "move_j":
            # The controller's own inverse kinematics (a real arm's calibrated model) for the planned pose,
            # on the planned branch: a calibrated UR lands on the pose, not on the nominal model's joints.
            q = self.arm.inverse_kinematics(w.pose, w.q)
            if q is None or np.abs(np.asarray(q) - w.q).max() > IK_MATCH_TOL_RAD:
                raise _Abort("fault", f"no_ik: the controller has no solution for {w.name} near the plan")
            self.arm.move_j(np.asarray(q, float), min(w.speed, rc.max_joint_speed), w.acceleration)
        else:
            cap = rc.approach_speed if w.name == "contact" else rc.max_linear_speed
            self.arm.move_l(w.pose, min(w.speed, cap), w.acceleration)
        deadline = self.motion_clock() + 1.5 * w.duration_s + 1.0
        while True:
            if self._stop_request.is_set():
                self.arm.stop()
                raise _Abort("stopped", f"stopped during {w.name}")
            self._check_arm()
            if watch_part and (gs := self.gripper.state()).object in ("lost", "none"):
                self.arm.stop()
                self.gripper.release()
                if self.cfg.executor.clear_view_after_failure and w.name in ("withdraw", "lift", "transfer"):
                    self._set(PHASE[w.name], "clear the view after a lost part", plan.id, "executor")
                    for rest in plan.waypoints[plan.waypoints.index(w) :]:
                        if rest.name in ("withdraw", "lift", "transfer"):
                            self._move(plan, rest, watch_part=False)
                raise _Abort("failed", f"part_lost: the part dropped during {w.name}{_why(gs)}")
            status = self.arm.motion_status()
            if status == "done":
                return
            if status == "failed":
                self._check_arm()
                raise _Abort("fault", f"move_failed: the {w.name} move did not complete")
            if self.motion_clock() > deadline:
                self.arm.stop()
                raise _Abort(
                    "fault", f"deadline: the {w.name} move took over {1.5 * w.duration_s + 1.0:.1f} s"
                )
            self._deliver()
            time.sleep(POLL_S)

    def _grip(self, plan: PickPlan) -> None:
        """Vacuum on; the part must be confirmed held within gripper.grip_timeout_s."""
        self.gripper.grip()
        end = time.monotonic() + self.cfg.gripper.grip_timeout_s
        while time.monotonic() < end:
            if self._stop_request.is_set():
                raise _Abort("stopped", "stopped while gripping")
            self._check_arm()
            if self.gripper.state().object == "held":
                self._emit("gripping", "grip confirmed", plan.id, "executor")
                return
            time.sleep(POLL_S)
        why = _why(self.gripper.state())
        self.gripper.release()
        # Back off the surface along the approach line (at the final approach's speed) before reporting.
        back, contact = plan.waypoint("approach"), plan.waypoint("contact")
        retreat = Waypoint(
            "approach", "move_l", back.pose, back.q, contact.speed, contact.acceleration, contact.duration_s
        )
        self._set("moving", "back off after a failed grip", plan.id, "executor")
        self._move(plan, retreat, watch_part=False)
        if self.cfg.executor.clear_view_after_failure:
            self._set("moving", "back to the plan's start after a failed grip", plan.id, "executor")
            for w in self._way_back(plan):
                self._move(plan, w, watch_part=False)
        raise _Abort(
            "failed", f"grip_not_confirmed: no part held within {self.cfg.gripper.grip_timeout_s} s{why}"
        )

    def _way_back(self, plan: PickPlan) -> list[Waypoint]:
        """From the approach pose back along the planned path to where the plan started: the approach line
        up to `above`, then the planned joint-space move reversed (to the end of `depart`, or to the start
        joints), each segment with its forward duration."""
        names = [w.name for w in plan.waypoints]
        above = plan.waypoint("above")
        back = [
            Waypoint(
                "above",
                "move_l",
                above.pose,
                above.q,
                plan.waypoint("approach").speed,
                above.acceleration,
                plan.waypoint("approach").duration_s,
            )
        ]
        if "depart" in names:
            dep = plan.waypoint("depart")
            back.append(
                Waypoint(
                    "depart", "move_j", dep.pose, dep.q, above.speed, above.acceleration, above.duration_s
                )
            )
        elif plan.q_start is not None:
            tool = kinematics.tool_matrix(self.cfg.robot.tool_offset_m)
            pose = kinematics.matrix_to_pose(kinematics.forward(plan.q_start, tool))
            back.append(
                Waypoint(
                    "depart",
                    "move_j",
                    pose,
                    np.asarray(plan.q_start, float),
                    above.speed,
                    above.acceleration,
                    above.duration_s,
                )
            )
        return back

    def _release(self, plan: PickPlan) -> None:
        """Vacuum off; the release must be confirmed (no object) within gripper.grip_timeout_s."""
        self.gripper.release()
        end = time.monotonic() + self.cfg.gripper.grip_timeout_s
        while time.monotonic() < end:
            self._check_arm()
            if self.gripper.state().object == "none":
                self._emit("releasing", "release confirmed", plan.id, "executor")
                return
            time.sleep(POLL_S)
        raise _Abort(
            "failed", f"release_not_confirmed: the part still held after {self.cfg.gripper.grip_timeout_s} s"
        )


def _why(state: GripperState) -> str:
    """The gripper's own words for a failure, as a suffix (" (the part slid ...)"), or ""."""
    why = state.extra.get("why")
    return f" ({why})" if why else ""
