"""The controller: the single owner of the dashboard's cell state, and its frame loop.

Who owns what:
- the controller thread (this module) owns the frame, perception's result and its ranking, the target
  override and the skipped objects, the picking mode and the failure memory, and through its parts the
  tuning (`app.control.tuning`), the vocabulary (`app.control.vocabulary`), the recording and the replay
  (`app.control.recordings`) and the pick statistics (`app.control.stats`);
- the executor (`robot.executor.Executor`) owns everything about a pick: plans, approvals, motion and
  outcomes. The controller offers plans and forwards approvals; it reads the executor's state from
  `Executor.status()` and from its events, and keeps no copy of it.

Every change comes in as a typed command (`app.control.commands`) through `submit(command, who)`, from any
thread (viser's callback pool, uvicorn's threads, tests): the role is checked there, and the command is
queued for the controller thread, which dispatches it (`_dispatch`) and answers with a `Reply`. `Stop` is
the one exception to the queue: `submit` calls `Executor.stop` at once in the caller's thread (motion must
stop even while the controller is busy with a frame), queues it for the log and answers without waiting
for the controller thread.

Frame loop (controller thread): capture -> `Pipeline.run` -> `rank` (weights, failure memory, override,
skips) -> `Executor.offer` for the target -> `Executor.new_frame` -> publish a `Snapshot` to the listeners
(the viser scene and panels). A new frame is captured when asked (`Capture`), after every pick outcome and
at the camera period while no plan waits for an operator; never while frozen (weight and suction-parameter
changes then re-rank or re-grasp the frozen frame). Every publication is a new, immutable `Snapshot`: a
reader holding an older one keeps a consistent view of its frame. A replayed frame is a dry run: the plan
shown is the executor's `preview`, which nobody can approve.

CAMERA LOST: a capture that raises, or a cell camera whose `health()` is not ok, sets `camera_lost` (the
reason): the offered plan is withdrawn, nothing is offered and no approval is accepted (`Picking`), and the
capture is retried every `CAMERA_RETRY_S` (a real backend reconnects inside `capture()`) until a frame
arrives. While no frame is due (a plan waits, a pick runs, the frame is frozen) the camera's health is read
every `CAMERA_PROBE_S`, and a camera that says when it last delivered is made to deliver a frame (dropped)
once that is older than `CAMERA_PROBE_S`: a camera that stops shows within about 2 s.
"""

from __future__ import annotations

import dataclasses
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from app.auth import Principal, allowed
from app.control import commands as cmds
from app.control.calibration import CalibrationSession
from app.control.commands import Command, Invalid, Reply
from app.control.documents import detections_doc, status_doc
from app.control.picking import Picking
from app.control.recordings import Recordings
from app.control.snapshot import PipelineLike, Snapshot
from app.control.stats import PickStats
from app.control.tuning import Tuning
from app.control.vocabulary import Vocabulary
from app.events import EventBus
from app.recording import RecordingCamera
from core.config import CellConfig
from core.frame import Frame
from pipeline.memory import FailureMemory
from pipeline.ranking import Ranking, rank
from pipeline.result import PipelineResult
from robot.executor import Event, Executor
from robot.interfaces import Camera

CAMERA_PROBE_S = 0.5
"""Between captures, the cell camera's health is read this often (see the module docstring)."""
CAMERA_RETRY_S = 0.5
"""While the camera is lost, a capture is tried this often."""


@dataclass(frozen=True)
class _Refresh:
    """Queued by the calibration's thread: republish (the Calibrate tab's view changed)."""


@dataclass
class _Queued:
    command: Command | Event | _Refresh
    who: Principal | None
    done: threading.Event = field(default_factory=threading.Event)
    reply: Reply | None = None


class Controller:
    """Owner of the cell's state; see the module docstring for the threads.

    `submit`, `snapshot`, `status`, `detections` and the parts' read-only views may be called from any
    thread; everything prefixed `_` runs on the controller thread. Listeners (`add_listener`) are called on
    the controller thread.
    """

    def __init__(
        self,
        cfg: CellConfig,
        camera: Camera,
        pipeline: PipelineLike,
        executor: Executor,
        classifier: Any = None,
        backend: str = "sim",
        camera_period_s: float = 1.0,
        ground_truth_masks: bool = False,
        refill: Callable[[], str] | None = None,
        config_path: str | None = None,
        mount_board: Callable[[str | None], None] | None = None,
        true_camera: Callable[[], Any] | None = None,
    ) -> None:
        """`ground_truth_masks`: use a simulated frame's ground-truth instance masks instead of the
        segmenter (tests and debugging of the later stages). `refill`: the simulated cell's new heap
        (returns what it built, in words; called on the controller thread, never during a pick); None on
        a real cell. `config_path`: the cell file an accepted calibration is written to; `mount_board`
        and `true_camera`: the simulated cell's board and true camera pose (`CalibrationSession`)."""
        self.cfg = cfg
        self.refill = refill
        self.ground_truth_masks = ground_truth_masks
        self.cell_camera = camera
        self.pipeline = pipeline
        self.executor = executor
        self.backend = backend
        self.camera_period_s = camera_period_s
        self.bus = EventBus()
        self.tuning = Tuning(cfg)
        self.vocabulary = Vocabulary(cfg, classifier if classifier is not None else pipeline.classifier)
        self.recordings = Recordings(cfg)
        self.stats = PickStats()
        self.memory = FailureMemory.for_cell(cfg.executor)
        """Candidates near recently failed picks are rejected (failed_before), and an object that failed
        twice is skipped, as the bench does (`pipeline.memory`)."""
        self.picking = Picking(cfg.executor, executor, self.stats, self.memory, self.recordings, self.bus)
        self.calibration = CalibrationSession(
            cfg,
            executor.arm,
            camera,
            executor,
            notify=lambda: self._q.put(_Queued(_Refresh(), None)),
            config_path=config_path,
            mount_board=mount_board,
            true_camera=true_camera,
        )
        self._calibrating = False
        """Whether the calibration ran at the last look (its end asks for a new frame)."""
        self.picking.paused = self._paused
        self._q: queue.Queue[_Queued] = queue.Queue()
        self._listeners: list[Callable[[Snapshot], None]] = []
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        # Controller thread only (read-only views go out in Snapshots and documents).
        self.frame_id = 0
        self.frame: Frame | None = None
        self.result: PipelineResult | None = None
        self.ranking: Ranking | None = None
        self.override: int | None = None
        self.skipped: set[int] = set()
        self.capture_requested = True
        self.last_capture_t = 0.0
        self.fps = 0.0
        self.latency_ms: dict[str, float] = {}
        self.last_error: str | None = None
        self.camera_lost: str | None = None
        """Why the cell's camera does not deliver (CAMERA LOST), or None while frames flow."""
        self._last_probe = 0.0
        # Published by the controller thread, read by any thread (each is replaced whole).
        self._snapshot = self._make_snapshot("status")
        self.status_doc: dict[str, Any] = {}
        self.detections_doc: dict[str, Any] = {}
        self._publish_documents()
        executor.subscribe(self._on_executor_event)

    # ---- any thread ---------------------------------------------------------------------------------

    def add_listener(self, fn: Callable[[Snapshot], None]) -> None:
        """Register a drawing callback (called on the controller thread after each change)."""
        self._listeners.append(fn)

    def start(self) -> None:
        self._thread = threading.Thread(target=self._loop, name="controller", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self.calibration.close()
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
        self.recordings.close()

    def submit(self, cmd: Command, who: Principal | None, timeout: float = 15.0) -> Reply:
        """Check the role, queue `cmd` for the controller thread and wait for its reply (`Stop`: act and
        answer at once, see the module docstring).

        `who=None` is the application itself (start-up, tests acting as the system). Any thread.
        """
        if who is not None and not allowed(who.role, cmd.ROLE):
            article = "an" if who.role[0] in "aeiou" else "a"
            return Reply(403, f"{cmd.NAME} needs the {cmd.ROLE} role; {who.name} is {article} {who.role}")
        on_controller = threading.current_thread() is self._thread
        if isinstance(cmd, cmds.Stop):
            # Stop acts at once from the caller's thread: motion must not wait behind a frame, and the
            # caller's answer must not wait behind a busy controller (it logs and republishes later).
            self.executor.stop(who.name if who else "system")
            if not on_controller:
                self._q.put(_Queued(cmd, who))
                return Reply(200, "stopped")
        if on_controller:
            return self._handle(cmd, who)
        item = _Queued(cmd, who)
        self._q.put(item)
        if not item.done.wait(timeout):
            return Reply(503, f"{cmd.NAME}: the controller did not answer within {timeout:.0f} s")
        assert item.reply is not None
        return item.reply

    def snapshot(self) -> Snapshot:
        """The latest published snapshot (immutable)."""
        return self._snapshot

    def status(self) -> dict[str, Any]:
        """The `/api/status` document (the latest one the controller published)."""
        return self.status_doc

    # ---- executor thread ----------------------------------------------------------------------------

    def _on_executor_event(self, event: Event) -> None:
        """Executor subscriber (runs on the executor thread): hand the event to the controller thread."""
        self._q.put(_Queued(event, None))

    # ---- controller thread: loop and dispatch -------------------------------------------------------

    def _loop(self) -> None:
        self._publish_documents()
        while not self._stop.is_set():
            try:
                item: _Queued | None = self._q.get(timeout=0.05)
            except queue.Empty:
                item = None
            if item is not None:
                if isinstance(item.command, _Refresh):
                    self._calibration_changed()
                elif isinstance(item.command, Event):
                    self._executor_event(item.command)
                else:
                    item.reply = self._handle(item.command, item.who)
                    item.done.set()
                continue  # drain commands and events before capturing
            if self._capture_due():
                try:
                    self._capture()
                except Exception as e:  # noqa: BLE001 - a failing frame is reported; the loop goes on
                    self.last_error = f"frame: {type(e).__name__}: {e}"
                    self.capture_requested = False
                    self.last_capture_t = time.monotonic()
                    self._publish_documents()
            elif not self.calibration.active and time.monotonic() - self._last_probe >= CAMERA_PROBE_S:
                self._probe_camera()

    def _capture_due(self) -> bool:
        if self.tuning.frozen or self.calibration.active:  # the calibration's thread owns the camera
            return False
        if self.capture_requested:
            return True
        st = self.executor.status()
        if st.busy or st.offered is not None:
            return False
        if self.camera_lost is not None:
            return time.monotonic() - self.last_capture_t >= CAMERA_RETRY_S
        if isinstance(self.camera, RecordingCamera) and not self.camera.auto_advance:
            return False  # the dashboard's replay advances when stepped
        return time.monotonic() - self.last_capture_t >= self.camera_period_s

    def _probe_camera(self) -> None:
        """Between captures: is the cell camera still delivering? (see the module docstring)"""
        self._last_probe = time.monotonic()
        cam = self.cell_camera
        h = cam.health()
        if h.status != "ok":
            self._set_camera_lost(h.reason or f"the camera is {h.status}")
            return
        age = h.age_s()
        if age is None or age < CAMERA_PROBE_S or self.recordings.replay is not None:
            return
        try:
            cam.capture()  # only to see that frames still flow: the scene stays the one perceived
        except Exception as e:  # noqa: BLE001 - any failure of the camera is CAMERA LOST
            self._set_camera_lost(str(e))
            return
        if self.camera_lost is not None:
            self._set_camera_lost(None)
            self.capture_requested = True

    def _set_camera_lost(self, reason: str | None) -> None:
        """CAMERA LOST (`reason`) or frames flowing again (None); withdraws the offered plan on a loss."""
        if reason == self.camera_lost:
            return
        self.camera_lost = reason
        self.picking.camera_lost = reason
        if reason is not None:
            self.executor.withdraw(f"CAMERA LOST: {reason}")
            self.picking.offer(None, self.frame_id, False)  # the refusal says why nothing is offered
        self.bus.publish("camera", state="lost" if reason else "ok", reason=reason)
        self._publish("status")

    def _handle(self, cmd: Command, who: Principal | None) -> Reply:
        name = who.name if who else "system"
        try:
            reply = self._dispatch(cmd, name)
        except Invalid as e:
            reply = Reply(e.code, str(e))
        except Exception as e:  # noqa: BLE001 - one failing command must not kill the controller thread
            self.last_error = f"{cmd.NAME}: {type(e).__name__}: {e}"
            reply = Reply(503, self.last_error)
        entry = {
            "who": name,
            "what": cmd.NAME,
            "args": cmd.args(),
            "code": reply.code,
            "message": reply.message,
        }
        self.recordings.log("action", **entry)
        self.bus.publish("action", **entry)
        return reply

    def _dispatch(self, cmd: Command, who: str) -> Reply:
        """Run one command on the controller thread: what each command does to the cell, in one place."""
        replaying = self._replayed()
        match cmd:
            case cmds.SetWeights():
                return self._retune(self.tuning.set_weights(cmd), regrasp=False)
            case cmds.SetGrasp():
                return self._retune(self.tuning.set_grasp(cmd), regrasp=True)
            case cmds.ResetTuning():
                return self._retune(self.tuning.reset(), regrasp=True)
            case cmds.LoadProfile():
                return self._retune(self.tuning.load_profile(cmd), regrasp=True)
            case cmds.SaveProfile():
                reply = self.tuning.save_profile(cmd)
                self.bus.publish("profiles", names=self.tuning.profile_names)
                return reply
            case cmds.Freeze():
                self.tuning.frozen = cmd.frozen
                self._publish("status")
                return Reply(200, "frozen" if cmd.frozen else "live")
            case cmds.SetVocabulary():
                reply = self.vocabulary.set_vocabulary(cmd)
                self.bus.publish("vocabulary", names=self.vocabulary.names)
                self._publish("status")  # every panel shows the new list (and the scene its trays) at once
                return reply
            case cmds.Teach():
                return self.vocabulary.teach(cmd, self.frame, self.ranking, self.frame_id)
            case cmds.Reclassify():
                return self._reclassify()
            case cmds.SetTarget():
                return self._set_target(cmd)
            case cmds.SetMode():
                self.picking.mode = cmd.mode
                if self.ranking is not None:
                    self.picking.maybe_auto_approve(self.ranking)
                self._publish("status")
                return Reply(200, f"mode {cmd.mode}")
            case cmds.Approve():
                reply = self.picking.approve(cmd.plan_id, who)
                self._publish("plan")
                return reply
            case cmds.Reject():
                reply, skip = self.picking.reject(cmd.plan_id, who)
                if skip is not None:
                    self.skipped.add(skip)
                    self.override = None if self.override == skip else self.override
                    self._rank()
                    self.picking.offer(self.ranking, self.frame_id, replaying)
                    self._publish("plan")
                    reply.data = {"target": self.ranking.target if self.ranking else None}
                return reply
            case cmds.Stop():
                if self.calibration.active:
                    self.calibration.cancel(who)
                self._publish("status")  # Executor.stop already ran in submit's caller thread
                return Reply(200, "stopped")
            case cmds.Acknowledge():
                d = self.executor.acknowledge(who)
                self._publish("status")
                if not d.accepted:
                    return Reply(409, f"acknowledge refused: {d.reason}")
                self.capture_requested = True
                return Reply(200, "acknowledged")
            case cmds.StartCalibration() | cmds.Hover():
                self._may_move_for_calibration(cmd.NAME, replaying)
                if isinstance(cmd, cmds.Hover):
                    reply = self.calibration.hover(cmd.point, who)
                else:
                    reply = self.calibration.start(who, cmd.approve_all, cmd.taught)
                    self._calibrating = True
                    self.picking.offer(None, self.frame_id, replaying)  # the refusal says why
                self._publish("calibration")
                return reply
            case cmds.RecordPose():
                reply = self.calibration.record_pose(who)
                self._publish("calibration")
                return reply
            case cmds.ClearPoses():
                reply = self.calibration.clear_poses(who)
                self._publish("calibration")
                return reply
            case cmds.ApproveMove():
                return self.calibration.approve_waiting(cmd.plan_id, who, cmd.rest)
            case cmds.CancelCalibration():
                return self.calibration.cancel(who)
            case cmds.AcceptCalibration():
                reply = self.calibration.accept(who)
                self.capture_requested = True  # the next frame carries the new camera pose
                self._publish("calibration")
                return reply
            case cmds.DiscardCalibration():
                reply = self.calibration.discard(who)
                self._publish("calibration")
                return reply
            case cmds.TeachWorld():
                background = None
                if self.result is not None and self.result.masks is not None:
                    background = self.result.masks == 0
                reply = self.calibration.teach_world(
                    cmd.c1, cmd.c2, cmd.length_m, cmd.width_m, self.frame, background
                )
                self._publish("calibration")
                return reply
            case cmds.AcceptWorld():
                reply = self.calibration.accept_world(who)
                self.capture_requested = True  # the next frame is in the taught world
                self._publish("calibration")
                return reply
            case cmds.DiscardWorld():
                reply = self.calibration.discard_world(who)
                self._publish("calibration")
                return reply
            case cmds.Capture():
                if self.calibration.active:
                    raise Invalid("capture: the calibration owns the camera until it ends", 409)
                self._capture()
                return Reply(200, f"frame {self.frame_id}", {"frame_id": self.frame_id})
            case cmds.RefillBin():
                return self._refill(replaying or self.recordings.replay is not None)
            case cmds.StartRecording():
                reply = self.recordings.start(who, self.frame, self.frame_id, self.detections_doc)
                self.bus.publish("recording", state="started", name=reply.data["name"])
                self._publish("status")
                return reply
            case cmds.StopRecording():
                reply = self.recordings.stop()
                self.bus.publish("recording", state="stopped", **reply.data)
                self._publish("status")
                return reply
            case cmds.Replay():
                n = len(self.recordings.open_replay(cmd).frames)
                self.capture_requested = True
                self.bus.publish("camera", source="replay", recording=cmd.name, frames=n)
                return Reply(200, f"replaying {cmd.name} ({n} frames)", {"frames": n})
            case cmds.LiveCamera():
                self.recordings.replay = None
                self.capture_requested = True
                self.bus.publish("camera", source="cell")
                return Reply(200, "live camera")
            case cmds.Step():
                cam = self.recordings.replay
                if cam is None:
                    raise Invalid("step needs a replay: start one first", 409)
                idx = cam.step(cmd.n) if cmd.n else cam.index
                self._capture()
                return Reply(200, f"frame {idx + 1} of {len(cam.frames)}", {"index": idx})
        raise Invalid(f"unknown command {type(cmd).__name__}", 404)

    def _paused(self) -> str | None:
        """Why no pick may be offered or approved now besides the camera (Picking asks), or None."""
        return "calibration is running (Calibrate tab)" if self.calibration.active else None

    def _may_move_for_calibration(self, what: str, replaying: bool) -> None:
        """Calibration and the hover check move the arm: only on the cell's live camera, in manual mode."""
        if replaying or self.recordings.replay is not None:
            raise Invalid(f"{what}: a replay is showing; go back to the live camera first", 409)
        if self.camera_lost is not None:
            raise Invalid(f"{what}: CAMERA LOST: {self.camera_lost}", 409)
        if self.picking.mode != "manual":
            raise Invalid(
                f"{what}: set the picking mode to manual first (in {self.picking.mode} mode a pick would "
                "follow at once)",
                409,
            )

    def _calibration_changed(self) -> None:
        """The calibration's thread changed its view; when it has ended, a new frame is due."""
        if self._calibrating and not self.calibration.active:
            self._calibrating = False
            self.capture_requested = True
        self._publish("calibration")

    def _refill(self, replaying: bool) -> Reply:
        """A new heap in the simulated cell's bin. The failure memory, skips and override were about the
        old heap's parts and go with it; the next frame is captured at once."""
        if self.refill is None:
            raise Invalid(
                "refill bin: only the simulated cell can be refilled (refill a real bin by hand)", 409
            )
        if replaying:
            raise Invalid("refill bin: a replay is showing; go back to the live camera first", 409)
        ex = self.executor.status()
        if ex.busy:
            raise Invalid(f"refill bin: the arm is busy ({ex.state}); refill when the pick has ended", 409)
        what = self.refill()
        self.memory.clear()
        self.skipped.clear()
        self.override = None
        self.bus.publish("refill", heap=what)
        self._capture()
        return Reply(200, f"bin refilled: {what}", {"frame_id": self.frame_id})

    # ---- controller thread: frames and ranking --------------------------------------------------------

    @property
    def camera(self) -> Camera:
        """The frame source now: the replayed recording, or the cell's camera."""
        return self.recordings.replay if self.recordings.replay is not None else self.cell_camera

    def _capture(self) -> None:
        self.capture_requested = False
        t0 = time.perf_counter()
        try:
            frame = self.camera.capture()
        except Exception as e:  # noqa: BLE001 - a failing camera is shown, not fatal
            self.last_error = f"camera: {e}"
            self.last_capture_t = time.monotonic()
            if self.camera is self.cell_camera:
                self._set_camera_lost(str(e))
            self._publish_documents()
            return
        if self.camera is self.cell_camera and self.camera_lost is not None:
            self._set_camera_lost(None)
        t1 = time.perf_counter()
        now = time.monotonic()
        if self.last_capture_t > 0:
            dt = now - self.last_capture_t
            self.fps = 1.0 / dt if self.fps == 0 else 0.8 * self.fps + 0.2 / max(dt, 1e-6)
        self.last_capture_t = now
        result = self.pipeline.run(frame, masks=frame.gt_masks if self.ground_truth_masks else None)
        self.frame_id += 1
        self.frame, self.result = frame, result
        self.override, self.skipped = None, set()
        self.memory.observe(result)
        self._rank()
        if self.stats.objects == 0:
            self.stats.objects = len(result.objects)
        self.latency_ms = {"capture": (t1 - t0) * 1e3, **result.timings_ms}
        if self.recordings.recorder is not None:
            self.recordings.recorder.add_frame(frame, self.frame_id)
            self.recordings.log("memory", frame_id=self.frame_id, **self.memory.to_json())
        self.executor.new_frame(self.frame_id)
        self.picking.offer(self.ranking, self.frame_id, self._replayed())
        self._publish("frame", t_start=t1)

    def _rank(self) -> None:
        """Rank the current result under the current weights, memory, override and skips (a new object)."""
        if self.result is not None:
            self.ranking = rank(self.result, self.tuning.weights, self.memory, self.override, self.skipped)

    def _retune(self, reply: Reply, regrasp: bool) -> Reply:
        """After a tuning change: re-grasp (new suction parameters) or re-rank the frozen frame, re-offer."""
        t0 = time.perf_counter()
        if regrasp and self.result is not None and self.frame is not None:
            self.result = self.pipeline.regrasp(self.frame, self.result, self.tuning.grasp)
        self._rank()
        self.picking.reoffer_if_changed(self.ranking, self.frame_id, self._replayed())
        self._publish("rerank", t_start=t0)
        self.latency_ms["rerank_to_scene"] = self.latency_ms.pop("frame_to_scene", 0.0)
        return reply

    def _set_target(self, cmd: cmds.SetTarget) -> Reply:
        if cmd.object_id is not None:
            o = self.ranking.object(cmd.object_id) if self.ranking is not None else None
            if o is None:
                raise Invalid(f"no object {cmd.object_id} in frame {self.frame_id}", 404)
            if not o.pickable:
                raise Invalid(f"object {cmd.object_id} offers no suction point: {o.rejected}", 409)
            self.skipped.discard(cmd.object_id)
        self.override = cmd.object_id
        self._rank()
        self.picking.offer(self.ranking, self.frame_id, self._replayed())
        self._publish("plan")
        target = self.ranking.target if self.ranking else None
        msg = (
            "automatic target" if cmd.object_id is None else f"target {cmd.object_id} (frame {self.frame_id})"
        )
        return Reply(200, msg, {"target": target, "frame_id": self.frame_id, "refusal": self.picking.refusal})

    def _reclassify(self) -> Reply:
        if self.frame is None or self.result is None:
            raise Invalid("no frame yet", 409)
        t0 = time.perf_counter()
        # The same frame perceived again: its age is still the one it had when it was first perceived.
        age = self.result.frame_age_s
        self.result = dataclasses.replace(
            self.pipeline.run(self.frame, masks=self.result.masks), frame_age_s=age
        )
        self._rank()
        self.picking.offer(self.ranking, self.frame_id, self._replayed())
        self._publish("rerank", t_start=t0)
        return Reply(200, "re-classified", {o.id: o.label for o in self.result.objects})

    def _executor_event(self, ev: Event) -> None:
        doc = ev.to_json()
        self.recordings.log("executor", **doc)
        self.bus.publish("executor", **doc)
        if ev.outcome is not None and self.calibration.owns(ev.outcome.plan_id):
            pass  # a calibration or hover move: no pick, and the camera is the calibration's
        elif ev.outcome is not None:
            self.picking.finished(ev.outcome, self.frame_id if self.recordings.recorder is not None else None)
            if not self.tuning.frozen:
                self.capture_requested = True
        elif ev.reason.startswith("expired:") and not self.calibration.owns(ev.plan_id):
            # A plan nobody decided on within executor.approval_ttl_s is offered afresh on the same frame
            # (the override stays), so the plan on screen is always one that can be approved.
            self.picking.offer(self.ranking, self.frame_id, self._replayed())
        self._publish("status")

    # ---- controller thread: publishing ----------------------------------------------------------------

    def _replayed(self) -> bool:
        """The current frame comes from a recording (the dashboard's replay or `seg2grasp replay`): a dry
        run, whose plans are shown and never executed."""
        return self.result is not None and self.result.source == "replay"

    def _make_snapshot(self, changed: str) -> Snapshot:
        replaying = self._replayed()
        return Snapshot(
            frame_id=self.frame_id,
            frame=self.frame,
            ranking=self.ranking,
            executor=self.executor.status(),
            plan=self.picking.plan_for(self.frame_id, replaying),
            dry_run=replaying,
            refusal=self.picking.refusal,
            grasp=self.tuning.grasp,
            mode=self.picking.mode,
            frozen=self.tuning.frozen,
            source=f"replay {self.camera.position()}" if isinstance(self.camera, RecordingCamera) else "cell",
            changed=changed,
            calibration=self.calibration.view(),
        )

    def _publish(self, changed: str, t_start: float | None = None) -> None:
        t0 = time.perf_counter()
        snap = self._make_snapshot(changed)
        self._snapshot = snap
        self._publish_documents()  # the panels drawn by the listeners show this change, not the last
        for fn in self._listeners:
            try:
                fn(snap)
            except Exception as e:  # noqa: BLE001 - a drawing error must not stop the cell
                self.last_error = f"scene: {type(e).__name__}: {e}"
        t1 = time.perf_counter()
        self.latency_ms["scene"] = (t1 - t0) * 1e3
        if t_start is not None:
            self.latency_ms["frame_to_scene"] = (t1 - t_start) * 1e3
        if changed == "frame" and self.ranking is not None:
            self.recordings.log("detections", **self.detections_doc)
        if changed in ("frame", "rerank"):
            self.bus.publish(
                "detections" if changed == "frame" else "rerank",
                frame_id=self.frame_id,
                target=snap.target,
                latency_ms={k: round(v, 2) for k, v in self.latency_ms.items()},
            )
        self._publish_documents()

    def _publish_documents(self) -> None:
        """The `/api/detections/latest` and `/api/status` documents (replaced whole)."""
        snap = self._make_snapshot("status")
        self.detections_doc = detections_doc(snap, self.override)
        self.status_doc = status_doc(self, snap)
