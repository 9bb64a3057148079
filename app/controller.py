"""The controller: the single owner of the dashboard's cell state.

One controller thread owns the frames, the pipeline results, the score weights and suction parameters,
the target override, the vocabulary, the picking mode, the recordings and the replay source. Everything
that changes them (a viser callback on viser's thread pool, an HTTP handler on uvicorn's loop or worker
threads, the executor's subscriber callback on the executor thread) calls `Controller.submit(...)`, which
checks the caller's role and enqueues a command; the controller thread validates it, acts and answers
with a `Reply`. The executor (`robot.executor.Executor`) owns motion: the controller only offers plans
and forwards approvals to it. `stop` is the one exception to the queue: it calls `Executor.stop` at once
from the caller's thread (motion must stop even while the controller is busy with a frame), then logs.

Frame loop (controller thread): capture -> `Pipeline.run` -> choose the effective target (override or
Alg. 1's T, minus skipped objects) -> `Executor.offer` -> `Executor.new_frame` -> listeners (the viser
scene) redraw. A new frame is captured when asked ("capture"), after every pick outcome, and at the
camera period while no plan waits for an operator; never while frozen (the integrator is tuning:
weight and suction-parameter changes re-rank or re-grasp the frozen current frame without a capture).
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import math
import queue
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np

from app.auth import Principal, Role, allowed
from app.events import EventBus
from app.recording import Recorder, RecordingCamera, list_recordings
from core.config import Category, CellConfig, GraspConfig
from core.frame import Frame
from pipeline.memory import FailureMemory
from pipeline.result import REASONS, PipelineResult, Weights, choose_target
from robot.interfaces import Camera

Mode = Literal["manual", "automatic", "exception"]
MODES: tuple[Mode, ...] = ("manual", "automatic", "exception")
BUSY_STATES = {"approved", "moving", "gripping", "lifting", "transferring", "releasing"}
_NAME_RE = re.compile(r"^[A-Za-z0-9_.-]{1,40}$")
_WEIGHT_KEYS = (("w_theta", "angle"), ("w_d", "distance"), ("w_g", "count"))

# Role needed by each command (checked in `submit`, in the caller's thread, for the GUI and the API alike).
COMMAND_ROLES: dict[str, Role] = {
    "weights": "integrator",
    "grasp": "integrator",
    "reset_tuning": "integrator",
    "profile_save": "integrator",
    "profile_load": "integrator",
    "freeze": "integrator",
    "vocabulary": "integrator",
    "teach": "integrator",
    "reclassify": "integrator",
    "target": "operator",
    "mode": "operator",
    "approve": "operator",
    "reject": "operator",
    "acknowledge": "operator",
    "stop": "operator",
    "record_start": "operator",
    "record_stop": "operator",
    "replay": "operator",
    "live_camera": "operator",
    "step": "operator",
    "capture": "operator",
    "snapshot": "viewer",
}


@dataclass
class Reply:
    """The answer to one command. `code` is an HTTP status (200, 202, 403, 404, 409, 422, 503)."""

    code: int
    message: str = ""
    data: Any = None

    @property
    def ok(self) -> bool:
        return self.code < 400


class Invalid(Exception):
    """A command's input is wrong (422) or conflicts with the state (409); carries the status."""

    def __init__(self, message: str, code: int = 422) -> None:
        super().__init__(message)
        self.code = code


class PipelineLike(Protocol):
    def run(self, frame: Frame, masks: np.ndarray | None = None) -> PipelineResult: ...

    def regrasp(self, frame: Frame, result: PipelineResult, grasp_cfg: GraspConfig) -> PipelineResult: ...


@dataclass
class Stats:
    """Pick counters (paper Sec. V: pr = N_g / N_t, or = N_g / N_o)."""

    attempts: int = 0
    successes: int = 0
    objects: int = 0
    """N_o: objects in the first frame of this session."""
    first_attempt_t: float | None = None
    history: list[tuple[float, int, int]] = field(default_factory=list)
    """(time, attempts, successes) after every outcome, for the chart."""

    def to_json(self) -> dict[str, Any]:
        pr = self.successes / self.attempts if self.attempts else 0.0
        orr = self.successes / self.objects if self.objects else 0.0
        hours = (time.time() - self.first_attempt_t) / 3600.0 if self.first_attempt_t else 0.0
        pph = self.successes / hours if hours > 1e-6 else 0.0
        return {
            "attempts": self.attempts,
            "successes": self.successes,
            "pr": round(pr, 4),
            "or": round(orr, 4),
            "picks_per_hour": round(pph, 1),
        }


@dataclass
class Snapshot:
    """What listeners draw: a consistent view of the controller's state after one change.

    Built by the controller thread; listeners must treat it as read-only.
    """

    frame_id: int
    frame: Frame | None
    result: PipelineResult | None
    target: int | None
    """The effective target (override, or Alg. 1's T among objects not skipped)."""
    override: int | None
    skipped: frozenset[int]
    plan: Any
    """The offered `PickPlan`, or None."""
    refusal: str | None
    """Why no plan is offered for the target (planning refusal), or None."""
    weights: Weights
    grasp: GraspConfig
    mode: Mode
    frozen: bool
    changed: str
    """What changed: "frame", "rerank", "plan", "status"."""


class Controller:
    """Owner of the cell's state; see the module docstring for the threads.

    `submit` may be called from any thread; everything else prefixed `_` runs on the controller thread.
    Listeners registered with `add_listener` are called on the controller thread.
    """

    def __init__(
        self,
        cfg: CellConfig,
        camera: Camera,
        pipeline: PipelineLike,
        executor: Any,
        classifier: Any = None,
        backend: str = "sim",
        camera_period_s: float = 1.0,
        ground_truth_masks: bool = False,
    ) -> None:
        """`ground_truth_masks`: use a simulated frame's ground-truth instance masks instead of the
        segmenter (tests and debugging of the later stages)."""
        self.cfg = cfg
        self.ground_truth_masks = ground_truth_masks
        self.cell_camera = camera
        self.camera: Camera = camera
        self.pipeline = pipeline
        self.executor = executor
        self.classifier = classifier if classifier is not None else getattr(pipeline, "classifier", None)
        self.backend = backend
        self.camera_period_s = camera_period_s
        self.bus = EventBus()
        self._q: queue.Queue[tuple[str, Principal | None, dict[str, Any], _Waiter | None]] = queue.Queue()
        self._listeners: list[Callable[[Snapshot], None]] = []
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        # State below: controller thread only (read-only copies go out in Snapshots and replies).
        self.frame_id = 0
        self.frame: Frame | None = None
        self.result: PipelineResult | None = None
        self.masks: np.ndarray | None = None
        g = cfg.grasp
        self.weights = Weights.normalised(g.w_theta, g.w_d, g.w_g)
        self.grasp = dataclasses.replace(g)
        self.override: int | None = None
        self.skipped: set[int] = set()
        self.plan: Any = None
        self.refusal: str | None = None
        self.mode: Mode = cfg.executor.mode
        self.frozen = False
        self.recorder: Recorder | None = None
        self.stats = Stats()
        self.capture_requested = True
        self.last_capture_t = 0.0
        self.fps = 0.0
        self.latency_ms: dict[str, float] = {}
        self.last_error: str | None = None
        self.executor_state = "idle"
        self._attempt_plans: set[str] = set()
        self._attempt_points: dict[str, Any] = {}
        """World suction point of each approved plan, for the failure memory when its outcome arrives."""
        self.failure_memory = FailureMemory()
        """Candidates near recently failed picks are rejected (failed_before), and an object that failed
        twice is skipped, as the bench does (`pipeline.memory`)."""
        self._plan_frames: dict[str, int] = {}
        """Frame id each offered plan was made for (to say "stale" when the scene changed since)."""
        self.profiles_path = Path(cfg.app.recordings_dir) / "profiles.json"
        self.profiles: dict[str, dict[str, Any]] = self._read_profiles()
        self.recording_names: list[str] = []
        """Names of the recordings on disk, refreshed by `recordings()` and when a recording stops."""
        self.recordings()
        # Published by the controller thread; read by any thread (a dict swap is atomic).
        self.status_doc: dict[str, Any] = {}
        self.detections_doc: dict[str, Any] = {}
        self._publish_detections()
        executor.subscribe(self._on_executor_event)

    # ---- any thread -------------------------------------------------------------------------------

    def add_listener(self, fn: Callable[[Snapshot], None]) -> None:
        """Register a drawing callback (called on the controller thread after each change)."""
        self._listeners.append(fn)

    def start(self) -> None:
        self._thread = threading.Thread(target=self._loop, name="controller", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
        if self.recorder is not None:
            self.recorder.close()
            self.recorder = None

    def submit(self, command: str, who: Principal | None, timeout: float = 15.0, **args: Any) -> Reply:
        """Check the role, enqueue `command` for the controller thread and wait for its reply.

        `who=None` is the application itself (start-up, tests acting as the system). Any thread.
        """
        needed = COMMAND_ROLES.get(command)
        if needed is None:
            return Reply(404, f"unknown command {command!r}")
        if who is not None and not allowed(who.role, needed):
            return Reply(403, f"{command} needs the {needed} role; {who.name} is a {who.role}")
        if command == "stop":
            # Stop acts at once from the caller's thread: motion must not wait behind a frame.
            self.executor.stop(who.name if who else "system")
        if threading.current_thread() is self._thread:
            return self._handle(command, who, args)
        waiter = _Waiter()
        self._q.put((command, who, args, waiter))
        if not waiter.done.wait(timeout):
            return Reply(503, f"{command}: the controller did not answer within {timeout:.0f} s")
        assert waiter.reply is not None
        return waiter.reply

    def status(self) -> dict[str, Any]:
        """The `/api/status` document (the latest one the controller published)."""
        return self.status_doc

    # ---- executor thread ---------------------------------------------------------------------------

    def _on_executor_event(self, event: Any) -> None:
        """Executor subscriber (runs on the executor thread): hand the event to the controller thread."""
        self._q.put(("_executor_event", None, {"event": event}, None))

    # ---- controller thread -------------------------------------------------------------------------

    def _loop(self) -> None:
        self._publish_status()
        while not self._stop.is_set():
            try:
                command, who, args, waiter = self._q.get(timeout=0.05)
            except queue.Empty:
                command = None
            if command is not None:
                reply = self._handle(command, who, args)
                if waiter is not None:
                    waiter.reply = reply
                    waiter.done.set()
                continue  # drain commands before capturing
            if self._plan_expired():
                # A plan nobody decided on within executor.approval_ttl_s is offered afresh on the same
                # frame (the override stays), so the plan on screen is always one that can be approved.
                self._offer()
                self._publish("plan")
                continue
            if self._capture_due():
                try:
                    self._capture()
                except Exception as e:  # noqa: BLE001 - a failing frame is reported; the loop goes on
                    self.last_error = f"frame: {type(e).__name__}: {e}"
                    self.capture_requested = False
                    self.last_capture_t = time.monotonic()
                    self._publish_status()

    def _plan_expired(self) -> bool:
        plan = self.plan
        if plan is None or self.executor_state in BUSY_STATES:
            return False
        return time.time() > float(getattr(plan, "expires_at", float("inf")))

    def _capture_due(self) -> bool:
        if self.frozen:
            return False
        if self.capture_requested:
            return True
        if self.executor_state in BUSY_STATES or self.plan is not None:
            return False
        if isinstance(self.camera, RecordingCamera) and not self.camera.auto_advance:
            return False
        return time.monotonic() - self.last_capture_t >= self.camera_period_s

    def _handle(self, command: str, who: Principal | None, args: dict[str, Any]) -> Reply:
        name = who.name if who else "system"
        try:
            if command == "_executor_event":
                self._executor_event(args["event"])
                return Reply(200)
            handler = getattr(self, f"_cmd_{command}")
            try:
                inspect.signature(handler).bind(name, **args)
            except TypeError as e:
                raise Invalid(f"{command}: {e}") from None
            reply = handler(name, **args)
        except Invalid as e:
            reply = Reply(e.code, str(e))
        except Exception as e:  # noqa: BLE001 - one failing command must not kill the controller thread
            self.last_error = f"{command}: {type(e).__name__}: {e}"
            reply = Reply(503, self.last_error)
        if command != "snapshot":
            self._log_action(name, command, args, reply)
        return reply

    def _log_action(self, who: str, command: str, args: dict[str, Any], reply: Reply) -> None:
        entry = {
            "who": who,
            "what": command,
            "args": _jsonable(args),
            "code": reply.code,
            "message": reply.message,
        }
        if self.recorder is not None:
            self.recorder.log("action", **entry)
        self.bus.publish("action", **entry)

    # capture and pipeline

    def _capture(self) -> None:
        self.capture_requested = False
        t0 = time.perf_counter()
        try:
            frame = self.camera.capture()
        except Exception as e:  # noqa: BLE001 - a failing camera is shown, not fatal
            self.last_error = f"camera: {e}"
            self.last_capture_t = time.monotonic()
            self._publish_status()
            return
        t1 = time.perf_counter()
        now = time.monotonic()
        if self.last_capture_t > 0:
            dt = now - self.last_capture_t
            self.fps = 1.0 / dt if self.fps == 0 else 0.8 * self.fps + 0.2 / max(dt, 1e-6)
        self.last_capture_t = now
        gt = frame.gt_masks if self.ground_truth_masks else None
        result = self.pipeline.run(frame, masks=gt)
        self.frame_id += 1
        self.frame = frame
        self.masks = result.masks if result.masks is not None else _masks_image(result, frame.shape)
        self._set_result(result)
        self.override = None
        self.skipped = set()
        if self.stats.objects == 0:
            self.stats.objects = len(result.objects)
        self.latency_ms = {"capture": (t1 - t0) * 1e3, **result.timings_ms}
        if self.recorder is not None:
            self.recorder.add_frame(frame, self.frame_id)
        self.executor.new_frame(self.frame_id)
        self.plan = None
        self._offer()
        self._publish("frame", t_start=t1)

    def _set_result(self, result: PipelineResult) -> None:
        """The current frame's result, ranked under the current weights, with remembered failures applied."""
        result.rerank(self.weights)
        self.failure_memory.apply(result)
        self.result = result

    def _effective_target(self) -> int | None:
        r = self.result
        if r is None:
            return None
        if self.override is not None:
            o = r.object(self.override)
            if o is not None and o.best is not None:
                return self.override
        pool = [o for o in r.objects if o.id not in self.skipped]
        return choose_target(pool, r.target_rule, r.camera_position, r.up)

    def _offer(self) -> None:
        """Offer a plan for the effective target; approve it at once in automatic modes."""
        self.plan = None
        self.refusal = None
        target = self._effective_target()
        if target is None or self.result is None:
            return
        if self.executor_state in BUSY_STATES:
            self.refusal = "a pick is in progress"
            return
        offered = self.executor.offer(self.result, target, self.frame_id)
        if getattr(offered, "waypoints", None) is not None and getattr(offered, "id", None):
            self.plan = offered
            self._plan_frames[offered.id] = self.frame_id
            doc = _plan_json(offered)
            if self.recorder is not None:
                self.recorder.log("plan", frame_id=self.frame_id, **doc)
            self.bus.publish("plan", frame_id=self.frame_id, **doc)
            self._maybe_auto_approve()
        else:
            reasons = getattr(offered, "reasons", None)
            self.refusal = "; ".join(reasons) if reasons else str(getattr(offered, "reason", offered))
            if self.recorder is not None:
                self.recorder.log("refusal", frame_id=self.frame_id, object_id=target, reason=self.refusal)
            self.bus.publish("refusal", frame_id=self.frame_id, object_id=target, reason=self.refusal)

    def _maybe_auto_approve(self) -> None:
        if self.plan is None or self.mode == "manual" or self.result is None:
            return
        if self.mode == "exception":
            o = self.result.object(self.plan.object_id)
            score = o.suction_json(self.weights)["score"] if o is not None and o.best is not None else 0.0
            conf = o.label_confidence if o is not None else 0.0
            ex = self.cfg.executor
            if score < ex.exception_min_score or conf < ex.exception_min_confidence:
                why = (
                    f"score {score:.2f}, confidence {conf:.2f} below the thresholds: waiting for an operator"
                )
                self.bus.publish("exception", plan_id=self.plan.id, reason=why)
                return
        self._approve(self.plan.id, "auto")

    def _approve(self, plan_id: str, who: str) -> Reply:
        d = self.executor.approve(plan_id, who)
        entry = {"plan_id": plan_id, "who": who, "accepted": bool(d.accepted), "reason": d.reason}
        if self.recorder is not None:
            self.recorder.log("approval", **entry)
        self.bus.publish("approval", **entry)
        if d.accepted:
            self._attempt_plans.add(plan_id)
            if self.plan is not None and self.plan.id == plan_id:
                self._attempt_points[plan_id] = self.plan.point_world
            self.stats.attempts += 1
            if self.stats.first_attempt_t is None:
                self.stats.first_attempt_t = time.time()
            self.plan = None
            self._publish("plan")
            return Reply(202, "approved", {"plan_id": plan_id})
        made_for = self._plan_frames.get(plan_id)
        if made_for is not None and made_for < self.frame_id:
            return Reply(
                409,
                f"approval refused: stale: plan {plan_id} was made for frame {made_for}, the scene is now "
                f"frame {self.frame_id} ({d.reason})",
            )
        return Reply(409, f"approval refused: {d.reason}")

    def _executor_event(self, ev: Any) -> None:
        state = str(getattr(ev, "state", ""))
        self.executor_state = state
        doc = {
            "state": state,
            "reason": getattr(ev, "reason", ""),
            "plan_id": getattr(ev, "plan_id", None),
            "who": getattr(ev, "who", None),
        }
        if self.recorder is not None:
            self.recorder.log("executor", **doc)
        self.bus.publish("executor", **doc)
        plan_id = doc["plan_id"]
        if state in ("done", "failed") or (state in ("fault", "stopped") and plan_id in self._attempt_plans):
            if plan_id in self._attempt_plans:
                self._attempt_plans.discard(plan_id)
                success = state == "done"
                if success:
                    self.stats.successes += 1
                self.stats.history.append((time.time(), self.stats.attempts, self.stats.successes))
                outcome = {"plan_id": plan_id, "success": success, "reason": doc["reason"]}
                point = self._attempt_points.pop(plan_id, None)
                if point is not None:
                    self.failure_memory.record(point, success, str(doc["reason"]))
                if self.recorder is not None:
                    self.recorder.log("outcome", **outcome)
                self.bus.publish("outcome", **outcome)
            if not self.frozen:
                self.capture_requested = True
        self._publish("status")

    # publishing

    def _snapshot(self, changed: str) -> Snapshot:
        return Snapshot(
            frame_id=self.frame_id,
            frame=self.frame,
            result=self.result,
            target=self._effective_target(),
            override=self.override,
            skipped=frozenset(self.skipped),
            plan=self.plan,
            refusal=self.refusal,
            weights=self.weights,
            grasp=self.grasp,
            mode=self.mode,
            frozen=self.frozen,
            changed=changed,
        )

    def _publish(self, changed: str, t_start: float | None = None) -> None:
        t0 = time.perf_counter()
        snap = self._snapshot(changed)
        self._publish_detections()
        self._publish_status()  # the status panel drawn by the listeners shows this change, not the last
        for fn in self._listeners:
            try:
                fn(snap)
            except Exception as e:  # noqa: BLE001 - a drawing error must not stop the cell
                self.last_error = f"scene: {type(e).__name__}: {e}"
        t1 = time.perf_counter()
        self.latency_ms["scene"] = (t1 - t0) * 1e3
        if t_start is not None:
            self.latency_ms["frame_to_scene"] = (t1 - t_start) * 1e3
        if changed == "frame" and self.recorder is not None and self.result is not None:
            self.recorder.log("detections", **self.detections_doc)
        if changed in ("frame", "rerank"):
            self.bus.publish(
                "detections" if changed == "frame" else "rerank",
                frame_id=self.frame_id,
                target=snap.target,
                latency_ms={k: round(v, 2) for k, v in self.latency_ms.items()},
            )
        self._publish_status()

    def _publish_detections(self) -> None:
        doc: dict[str, Any] = (
            self.result.to_json() if self.result is not None else {"objects": [], "target": None}
        )
        doc["target"] = self._effective_target()
        doc["alg1_target"] = self.result.target if self.result is not None else None
        doc["override"] = self.override
        doc["frame_id"] = self.frame_id
        doc["plan"] = (
            {"id": self.plan.id, "object_id": self.plan.object_id, "expires_at": self.plan.expires_at}
            if self.plan is not None
            else None
        )
        doc["refusal"] = self.refusal
        doc["weights"] = self.weights.to_json()
        self.detections_doc = doc

    def _publish_status(self) -> None:
        arm = self.executor.arm if hasattr(self.executor, "arm") else None
        robot: dict[str, Any] = {"backend": self.backend, "connected": False, "state": self.executor_state}
        try:
            robot["state"] = str(self.executor.state)
            self.executor_state = robot["state"]
        except Exception:  # noqa: BLE001 - status must be answerable even with a broken executor
            pass
        gripper: dict[str, Any] = {"connected": False}
        try:
            if arm is not None:
                robot["connected"] = bool(arm.is_connected)
                if arm.is_connected:
                    st = arm.state()
                    robot.update(link=st.link, safety_mode=st.safety_mode, protective_stop=st.protective_stop)
            grip = getattr(self.executor, "gripper", None)
            if grip is not None:
                gripper["connected"] = bool(grip.is_connected)
                if grip.is_connected:
                    gs = grip.state()
                    gripper.update(object=gs.object, vacuum_on=gs.vacuum_on, pressure_kpa=gs.pressure_kpa)
        except Exception as e:  # noqa: BLE001
            robot["error"] = str(e)
        self.status_doc = {
            "mode": self.mode,
            "robot": robot,
            "gripper": gripper,
            "camera": {
                "fps": round(self.fps, 2),
                "source": "replay" if isinstance(self.camera, RecordingCamera) else "cell",
            },
            "frame_id": self.frame_id,
            "frozen": self.frozen,
            "recording": self.recorder.name if self.recorder is not None else None,
            "latency_ms": {k: round(v, 2) for k, v in self.latency_ms.items()},
            "stats": self.stats.to_json(),
            "error": self.last_error,
        }

    # ---- commands (controller thread) --------------------------------------------------------------

    def _cmd_snapshot(self, who: str) -> Reply:
        return Reply(200, data=self._snapshot("status"))

    def _cmd_capture(self, who: str) -> Reply:
        self._capture()
        return Reply(200, f"frame {self.frame_id}", {"frame_id": self.frame_id})

    def _cmd_freeze(self, who: str, frozen: bool) -> Reply:
        if not isinstance(frozen, bool):
            raise Invalid("frozen must be true or false")
        self.frozen = frozen
        self._publish("status")
        return Reply(200, "frozen" if frozen else "live")

    def _cmd_weights(self, who: str, w_theta: Any, w_d: Any, w_g: Any) -> Reply:
        try:
            self.weights = Weights.normalised(w_theta, w_d, w_g)
        except ValueError as e:
            raise Invalid(str(e)) from None
        self._rerank()
        return Reply(200, "re-ranked", self.weights.to_json())

    def _rerank(self) -> None:
        t0 = time.perf_counter()
        if self.result is not None:
            self.result.rerank(self.weights)
            self._reoffer_if_changed()
        self._publish("rerank", t_start=t0)
        self.latency_ms["rerank_to_scene"] = self.latency_ms.pop("frame_to_scene", 0.0)

    def _reoffer_if_changed(self) -> None:
        """Offer a new plan when the target or its suction point moved (re-ranking never captures)."""
        target = self._effective_target()
        if self.plan is not None and target == self.plan.object_id and self.result is not None:
            o = self.result.object(target)
            sp = getattr(self.plan, "point_world", None)
            if o is not None and o.best is not None and sp is not None:
                if np.allclose(np.asarray(sp, float), o.candidates.points[o.best], atol=1e-6):
                    return
        self._offer()

    def _cmd_grasp(
        self, who: str, cup_radius_m: Any = None, phi_deg: Any = None, delta_deg: Any = None, psi: Any = None
    ) -> Reply:
        changes: dict[str, Any] = {}
        if cup_radius_m is not None:
            changes["cup_radius_m"] = _number(cup_radius_m, "cup_radius_m", 0.003, 0.1)
        if phi_deg is not None:
            changes["phi_deg"] = _number(phi_deg, "phi_deg", 0.0, 90.0)
        if delta_deg is not None:
            changes["delta_deg"] = _number(delta_deg, "delta_deg", 0.0, 90.0)
        if psi is not None:
            p = _number(psi, "psi", 1, 10000)
            if p != int(p):
                raise Invalid("psi must be a whole number")
            changes["psi"] = int(p)
        self.grasp = dataclasses.replace(self.grasp, **changes)
        self._regrasp()
        return Reply(200, "re-grasped", dataclasses.asdict(self.grasp))

    def _regrasp(self) -> None:
        t0 = time.perf_counter()
        if self.result is not None and self.frame is not None:
            self._set_result(self.pipeline.regrasp(self.frame, self.result, self.grasp))
            self._offer()
        self._publish("rerank", t_start=t0)

    def _cmd_reset_tuning(self, who: str) -> Reply:
        g = self.cfg.grasp
        self.weights = Weights.normalised(g.w_theta, g.w_d, g.w_g)
        self.grasp = dataclasses.replace(g)
        self._regrasp()
        return Reply(200, "defaults restored")

    def _cmd_profile_save(self, who: str, name: Any) -> Reply:
        name = _profile_name(name)
        self.profiles[name] = {
            "weights": self.weights.to_json(),
            "grasp": _grasp_params(self.grasp),
        }
        self._write_profiles()
        self.bus.publish("profiles", names=sorted(self.profiles))
        return Reply(200, f"profile {name} saved", sorted(self.profiles))

    def _cmd_profile_load(self, who: str, name: Any) -> Reply:
        name = _profile_name(name)
        p = self.profiles.get(name)
        if p is None:
            raise Invalid(f"no profile named {name!r}", 404)
        w = p["weights"]
        # Profiles saved before the weights took the paper's names hold angle / distance / count.
        self.weights = Weights.normalised(*(w[k] if k in w else w[o] for k, o in _WEIGHT_KEYS))
        self.grasp = dataclasses.replace(self.grasp, **p["grasp"])
        self._regrasp()
        return Reply(200, f"profile {name} loaded", p)

    def _cmd_target(self, who: str, object_id: Any) -> Reply:
        if object_id is not None:
            if isinstance(object_id, bool) or not isinstance(object_id, int):
                raise Invalid("object_id must be an integer or null")
            o = self.result.object(object_id) if self.result is not None else None
            if o is None:
                raise Invalid(f"no object {object_id} in frame {self.frame_id}", 404)
            if o.best is None:
                raise Invalid(f"object {object_id} offers no suction point: {o.rejected}", 409)
        self.override = object_id
        if object_id is not None:
            self.skipped.discard(object_id)
        self._offer()
        self._publish("plan")
        msg = f"target {object_id}" if object_id is not None else "automatic target"
        return Reply(200, msg, {"target": self._effective_target(), "refusal": self.refusal})

    def _cmd_mode(self, who: str, mode: Any) -> Reply:
        if mode not in MODES:
            raise Invalid(f"mode must be one of {', '.join(MODES)}")
        self.mode = mode
        self._maybe_auto_approve()
        self._publish("status")
        return Reply(200, f"mode {mode}")

    def _cmd_approve(self, who: str, plan_id: Any) -> Reply:
        if not isinstance(plan_id, str) or not plan_id:
            raise Invalid("plan_id must be a non-empty string")
        return self._approve(plan_id, who)

    def _cmd_reject(self, who: str, plan_id: Any) -> Reply:
        if not isinstance(plan_id, str) or not plan_id:
            raise Invalid("plan_id must be a non-empty string")
        d = self.executor.reject(plan_id, who)
        if not d.accepted:
            return Reply(409, f"reject refused: {d.reason}")
        if self.plan is not None and self.plan.id == plan_id:
            self.skipped.add(self.plan.object_id)
            if self.override == self.plan.object_id:
                self.override = None
        self._offer()
        self._publish("plan")
        return Reply(200, "skipped", {"target": self._effective_target()})

    def _cmd_stop(self, who: str) -> Reply:
        # Executor.stop already ran in the caller's thread (see submit); here only the state follows.
        self.plan = None
        self._publish("status")
        return Reply(200, "stopped")

    def _cmd_acknowledge(self, who: str) -> Reply:
        d = self.executor.acknowledge(who)
        self._publish("status")
        if not d.accepted:
            return Reply(409, f"acknowledge refused: {d.reason}")
        self.capture_requested = True
        return Reply(200, "acknowledged")

    def _cmd_vocabulary(self, who: str, categories: Any, renames: Any = None) -> Reply:
        cats = _categories(categories)
        if renames is not None and (
            not isinstance(renames, dict)
            or not all(isinstance(k, str) and isinstance(v, str) for k, v in renames.items())
        ):
            raise Invalid("renames must map old category names to new ones")
        if self.classifier is not None:
            if renames:
                self.classifier.set_vocabulary(cats, renames=renames)
            else:
                self.classifier.set_vocabulary(cats)
        self.cfg.vocabulary.categories[:] = cats
        self.bus.publish("vocabulary", names=[c.name for c in cats])
        self._publish("status")  # every panel shows the new list (and the scene its trays) at once
        return Reply(200, f"{len(cats)} categories", self.vocabulary_json())

    def vocabulary_json(self) -> dict[str, Any]:
        """The vocabulary document (any thread: the list is replaced in place by the controller only)."""
        return {
            "categories": [
                {"name": c.name, "prompts": list(c.prompts), "place": list(c.place)}
                for c in list(self.cfg.vocabulary.categories)
            ]
        }

    def _cmd_teach(self, who: str, object_id: Any, category: Any) -> Reply:
        if self.classifier is None:
            raise Invalid("this classifier backend cannot be taught", 409)
        names = [c.name for c in self.cfg.vocabulary.categories]
        if category not in names:
            raise Invalid(f"unknown category {category!r}; known: {', '.join(names)}")
        if isinstance(object_id, bool) or not isinstance(object_id, int):
            raise Invalid("object_id must be an integer")
        o = self.result.object(object_id) if self.result is not None else None
        if o is None or self.frame is None:
            raise Invalid(f"no object {object_id} in frame {self.frame_id}", 404)
        self.classifier.teach(self.frame, o.mask, self.frame.points_world(), category)
        return Reply(200, f"object {object_id} taught as {category}")

    def _cmd_reclassify(self, who: str) -> Reply:
        if self.frame is None:
            raise Invalid("no frame yet", 409)
        t0 = time.perf_counter()
        result = self.pipeline.run(self.frame, masks=self.masks)
        self._set_result(result)
        self._offer()
        self._publish("rerank", t_start=t0)
        return Reply(200, "re-classified", {o.id: o.label for o in result.objects})

    def _cmd_record_start(self, who: str) -> Reply:
        if self.recorder is not None:
            raise Invalid(f"already recording {self.recorder.name}", 409)
        self.recorder = Recorder(self.cfg.app.recordings_dir)
        self.recorder.log("action", who=who, what="record_start")
        if self.frame is not None:
            self.recorder.add_frame(self.frame, self.frame_id)
            self.recorder.log("detections", **self.detections_doc)
        self.bus.publish("recording", state="started", name=self.recorder.name)
        self._publish("status")  # the panels show it at once
        return Reply(200, f"recording {self.recorder.name}", {"name": self.recorder.name})

    def _cmd_record_stop(self, who: str) -> Reply:
        if self.recorder is None:
            raise Invalid("not recording", 409)
        name, frames = self.recorder.name, self.recorder.frames
        self.recorder.close()
        self.recorder = None
        self.recordings()
        self.bus.publish("recording", state="stopped", name=name, frames=frames)
        self._publish("status")  # the panels list the new recording at once
        return Reply(200, f"recording {name} stopped ({frames} frames)", {"name": name, "frames": frames})

    def recordings(self) -> list[dict[str, Any]]:
        """Recordings on disk (any thread: reads the directory only)."""
        recs = list_recordings(self.cfg.app.recordings_dir)
        self.recording_names = [r["name"] for r in recs]
        return recs

    def _cmd_replay(self, who: str, name: Any) -> Reply:
        if not isinstance(name, str) or not _NAME_RE.match(name):
            raise Invalid("name must be a recording name (letters, digits, '-', '_', '.')")
        path = Path(self.cfg.app.recordings_dir) / name
        if not path.is_dir():
            raise Invalid(f"no recording named {name!r}", 404)
        cam = RecordingCamera(path)
        cam.connect()
        cam.auto_advance = False
        self.camera = cam
        self.capture_requested = True
        self.bus.publish("camera", source="replay", recording=name, frames=len(cam.frames))
        return Reply(200, f"replaying {name} ({len(cam.frames)} frames)", {"frames": len(cam.frames)})

    def _cmd_live_camera(self, who: str) -> Reply:
        self.camera = self.cell_camera
        self.capture_requested = True
        self.bus.publish("camera", source="cell")
        return Reply(200, "live camera")

    def _cmd_step(self, who: str, n: Any = 1) -> Reply:
        if not isinstance(self.camera, RecordingCamera):
            raise Invalid("step needs a replay: start one first", 409)
        if isinstance(n, bool) or not isinstance(n, int) or abs(n) > 100000:
            raise Invalid("n must be an integer")
        idx = self.camera.step(n) if n else self.camera.index
        self._capture()
        return Reply(200, f"frame {idx + 1} of {len(self.camera.frames)}", {"index": idx})

    # profiles on disk

    def _read_profiles(self) -> dict[str, dict[str, Any]]:
        try:
            data = json.loads(self.profiles_path.read_text())
            return data if isinstance(data, dict) else {}
        except (OSError, json.JSONDecodeError):
            return {}

    def _write_profiles(self) -> None:
        self.profiles_path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.profiles_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(self.profiles, indent=1))
        tmp.replace(self.profiles_path)


class _Waiter:
    def __init__(self) -> None:
        self.done = threading.Event()
        self.reply: Reply | None = None


def _number(v: Any, name: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise Invalid(f"{name} must be a number, got {v!r}")
    x = float(v)
    if not math.isfinite(x):
        raise Invalid(f"{name} must be finite")
    if not lo <= x <= hi:
        raise Invalid(f"{name} must lie in [{lo:g}, {hi:g}], got {x:g}")
    return x


def _profile_name(name: Any) -> str:
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise Invalid("a profile name is 1-40 letters, digits, '-', '_' or '.'")
    return name


def _grasp_params(g: GraspConfig) -> dict[str, Any]:
    return {"cup_radius_m": g.cup_radius_m, "phi_deg": g.phi_deg, "delta_deg": g.delta_deg, "psi": g.psi}


def _categories(raw: Any) -> list[Category]:
    if not isinstance(raw, list) or not raw:
        raise Invalid("categories must be a non-empty list")
    out: list[Category] = []
    for i, c in enumerate(raw):
        if isinstance(c, Category):
            c = {"name": c.name, "prompts": list(c.prompts), "place": list(c.place)}
        if not isinstance(c, dict):
            raise Invalid(f"categories[{i}] must be an object")
        name = c.get("name")
        if not isinstance(name, str) or not name.strip() or len(name) > 60 or name == "unknown":
            raise Invalid(
                f"categories[{i}].name must be a non-empty name (not 'unknown'), at most 60 characters"
            )
        prompts = c.get("prompts", [])
        if not isinstance(prompts, list) or not all(isinstance(p, str) and len(p) <= 200 for p in prompts):
            raise Invalid(f"categories[{i}].prompts must be a list of strings")
        place = c.get("place", (0.0, -0.45, 0.15))
        if not isinstance(place, (list, tuple)) or len(place) != 3:
            raise Invalid(f"categories[{i}].place must be [x, y, z]")
        xyz = tuple(_number(v, f"categories[{i}].place", -3.0, 3.0) for v in place)
        out.append(Category(name.strip(), list(prompts), xyz))  # type: ignore[arg-type]
    names = [c.name for c in out]
    if len(set(names)) != len(names):
        raise Invalid("category names must be unique")
    return out


def _masks_image(result: PipelineResult, shape: tuple[int, int]) -> np.ndarray:
    """Instance ids of the result's objects, (H, W) uint16."""
    m = np.zeros(shape, np.uint16)
    for o in result.objects:
        m[o.mask] = o.id
    return m


def _plan_json(plan: Any) -> dict[str, Any]:
    return {
        "plan_id": plan.id,
        "object_id": plan.object_id,
        "expires_at": getattr(plan, "expires_at", None),
        "waypoints": len(getattr(plan, "waypoints", []) or []),
    }


def _jsonable(args: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for k, v in args.items():
        if isinstance(v, (str, int, float, bool, type(None))):
            out[k] = v
        elif isinstance(v, (list, dict, tuple)):
            out[k] = json.loads(json.dumps(v, default=str))
        else:
            out[k] = str(v)
    return out


def reason_name(code: int) -> str:
    """Readable name of a candidate's rejection code."""
    return REASONS[code] or "valid"
