"""The dashboard's hand-eye calibration (the Calibrate tab, integrators only) and the hover check.

The procedure is `robot.calibration.run_procedure`, the one `seg2grasp calibrate` runs: poses in a cone in
front of the camera, each a move plan of the executor (`Executor.offer_move`: checked when offered and
again just before motion), executed only once an integrator approves it here (or, after *Approve this and
the rest*, as soon as it is offered), the board found in each frame, the solvers compared, outliers
dropped. Nothing is written until the integrator accepts the result: then `camera.T_base_camera` is set
for this session (the frames carry the new camera pose from the next one on) and written to the cell file
that `seg2grasp serve --config` was given.

Threads: the controller thread calls every public method except `view` (any thread). The procedure runs on
its own thread, "calibration", because it waits for approvals and motions that the controller thread must
never wait for (Stop, events). While it runs it owns the cell's camera: the controller captures nothing,
offers no pick and accepts no pick approval (`active`). It tells the controller of each change through
`notify` (which queues a republication on the controller thread).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import cv2
import numpy as np
import numpy.typing as npt

from app.control.commands import Invalid, Reply
from core.config import CellConfig, write_matrix
from core.errors import UserError
from core.frame import Frame
from robot import calibration as cal
from robot import kinematics
from robot.cameras.base import StreamingCamera
from robot.executor import Executor
from robot.interfaces import Arm, Camera, DeviceError
from robot.planning import PickPlan, Refusal

State = Literal["idle", "running", "solved", "failed"]
PREVIEW_S = 0.7
"""While a move waits for its approval, the camera image (with the board found in it) is renewed this
often."""
IMAGE_WIDTH = 480
"""Width of the image shown in the tab, pixels."""
HOVER_M = 0.010
"""The hover check holds the TCP this far above the clicked point."""


@dataclass(frozen=True)
class CalibrationView:
    """What the Calibrate tab shows: one consistent copy of the session (any thread)."""

    state: State
    message: str
    """What is happening, or how it ended, in words."""
    visited: int
    poses: int
    waiting: dict[str, Any] | None
    """The move that waits for an approval: plan_id, label, point_world, duration_s."""
    so_far: dict[str, Any] | None
    """The solution from the views so far: poses_used, residual_mm, residual_deg (three views or more)."""
    result: dict[str, Any] | None
    """At the end: `robot.calibration.result_doc` (per-pose residuals, solvers, error_vs_truth_* in the
    simulated cell)."""
    image: npt.NDArray[np.uint8] | None
    """The latest camera image with the board as detected drawn over it."""
    image_seq: int
    approve_all: bool
    accepted: str | None
    """After *Accept*: where the camera pose went."""
    config_path: str | None
    taught: list[list[float]] | None = None
    """The recorded calibration poses, [x, y, z, rx, ry, rz] each (base frame, ur_rtde's TCP pose)."""
    world: dict[str, Any] | None = None
    """A taught world frame waiting for acceptance: T_world_base, the change from the one in use
    (change_mm, change_deg) and the fit's report (`robot.world_frame`)."""


class CalibrationSession:
    """See the module docstring for the threads."""

    def __init__(
        self,
        cfg: CellConfig,
        arm: Arm,
        camera: Camera,
        executor: Executor,
        notify: Callable[[], None],
        config_path: str | None = None,
        mount_board: Callable[[str | None], None] | None = None,
        true_camera: Callable[[], npt.NDArray[np.float64]] | None = None,
    ) -> None:
        """`mount_board(where)`: the simulated cell puts its board on the tool ("tool") or away (None);
        `true_camera()`: the simulator's camera pose in the base frame (the result's error against it)."""
        self.cfg = cfg
        self.arm = arm
        self.camera = camera
        self.executor = executor
        self.notify = notify
        self.config_path = config_path
        self.mount_board = mount_board
        self.true_camera = true_camera
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._decided = threading.Event()
        self._state: State = "idle"
        self._message = "not started"
        self._visited = 0
        self._poses = 0
        self._waiting: PickPlan | None = None
        self._approved: str | None = None
        """The waiting plan's id once an integrator approved it (the procedure thread then executes it)."""
        self._approver = ""
        self._approve_all = False
        self._cancel = False
        self._so_far: dict[str, Any] | None = None
        self._result: dict[str, Any] | None = None
        self._image: npt.NDArray[np.uint8] | None = None
        self._image_seq = 0
        self._accepted: str | None = None
        self._plan_ids: set[str] = set()
        self._world: dict[str, Any] | None = None
        self._taught: list[npt.NDArray[np.float64]] = []
        """Calibration poses recorded with `record_pose` (T_base_tool), in order."""
        """A taught world frame waiting for *Accept world frame*: T_world_base and the fit's report."""

    # ---- any thread -----------------------------------------------------------------------------------

    @property
    def active(self) -> bool:
        """The procedure runs: it owns the camera, and no pick may be offered or approved."""
        t = self._thread
        return t is not None and t.is_alive()

    def owns(self, plan_id: str | None) -> bool:
        """Whether `plan_id` is one of this session's moves (not a pick: no statistics, no memory)."""
        with self._lock:
            return plan_id in self._plan_ids

    def view(self) -> CalibrationView:
        offered = self.executor.status().offered
        with self._lock:
            w = self._waiting
            if w is not None and not self.active and (offered is None or offered.id != w.id):
                w = self._waiting = None  # a hover replaced by a pick's plan, or gone with a new frame
            waiting = (
                None
                if w is None
                else {
                    "plan_id": w.id,
                    "label": w.category,
                    "point_world": [round(float(v), 4) for v in w.point_world],
                    "duration_s": round(w.duration_s, 2),
                }
            )
            return CalibrationView(
                self._state,
                self._message,
                self._visited,
                self._poses,
                waiting,
                self._so_far,
                self._result,
                self._image,
                self._image_seq,
                self._approve_all,
                self._accepted,
                self.config_path,
                [[round(float(v), 5) for v in kinematics.matrix_to_pose(t)] for t in self._taught],
                self._world,
            )

    def to_json(self) -> dict[str, Any]:
        """`/api/calibration`: the view without the image."""
        v = self.view()
        return {
            "state": v.state,
            "message": v.message,
            "visited": v.visited,
            "poses": v.poses,
            "waiting": v.waiting,
            "so_far": v.so_far,
            "result": v.result,
            "approve_all": v.approve_all,
            "accepted": v.accepted,
            "config_file": v.config_path,
            "taught_poses": v.taught,
            "world": v.world,
        }

    # ---- controller thread: commands -------------------------------------------------------------------

    def start(self, who: str, approve_all: bool, taught: bool = False) -> Reply:
        """Start the procedure (the caller checked that no pick runs and the camera is the cell's);
        `taught`: visit the poses recorded with `record_pose` instead of generated ones."""
        if self.active:
            raise Invalid("calibration is already running", 409)
        if self.cfg.calibration.mode != "eye-to-hand":
            raise Invalid(
                "calibrate: only eye-to-hand (a fixed camera, the board on the tool) runs so far", 409
            )
        st = self.executor.status()
        if st.busy or st.state in ("fault", "stopped"):
            raise Invalid(f"calibrate: the arm is {st.state}; start when it is idle", 409)
        with self._lock:
            poses = [p.copy() for p in self._taught] if taught else None
        if poses is not None and len(poses) < 3:
            raise Invalid(f"calibrate: {len(poses)} taught poses; record at least 3 first", 409)
        rough = self._rough_pose() if poses is None else None
        with self._lock:
            self._state, self._message = "running", "planning the poses"
            self._visited = self._poses = 0
            self._waiting, self._approved, self._cancel = None, None, False
            self._approve_all = approve_all
            self._so_far = self._result = None
            self._accepted = None
        self.executor.withdraw("calibration started")
        self._thread = threading.Thread(
            target=self._run, args=(who, rough, poses), name="calibration", daemon=True
        )
        self._thread.start()
        return Reply(202, "calibration started")

    def approve(self, plan_id: str, who: str, rest: bool) -> Reply:
        """An integrator approves the waiting move (`rest`: and every later move of this run)."""
        with self._lock:
            w = self._waiting
            if w is None or w.id != plan_id:
                have = f"the waiting move is {w.id}" if w is not None else "no move waits"
                raise Invalid(f"approve move: {plan_id} is not the waiting move ({have})", 409)
            self._approved, self._approver = plan_id, who
            self._approve_all = self._approve_all or rest
        self._decided.set()
        return Reply(202, f"approved {w.category}")

    def cancel(self, who: str) -> Reply:
        """Stop the procedure after the move under way (the arm goes back home once approved). A stop of
        the arm itself is Stop's."""
        if not self.active:
            raise Invalid("no calibration is running", 409)
        with self._lock:
            self._cancel = True
            self._approve_all = False
        self._decided.set()
        return Reply(200, f"calibration cancelled by {who}")

    def accept(self, who: str) -> Reply:
        """Use the result: frames carry the new camera pose from now on, and the cell file keeps it."""
        with self._lock:
            result = self._result if self._state == "solved" else None
        if result is None:
            raise Invalid("accept: no calibration result waits (run one first)", 409)
        matrix = result["T_base_camera"]
        where = "this session only (serve was started without --config: nothing to write)"
        if self.config_path is not None:
            try:
                write_matrix(self.config_path, "camera", "T_base_camera", matrix)
            except (OSError, UserError) as e:
                raise Invalid(f"accept: cannot write {self.config_path}: {e}", 409) from None
            where = f"camera.T_base_camera in {self.config_path}"
        apply_camera_pose(self.cfg, self.camera, matrix)
        with self._lock:
            self._accepted = where
            self._state, self._message = "idle", f"accepted by {who}: {where}"
        return Reply(200, f"camera pose accepted: {where}", {"T_base_camera": matrix})

    def discard(self, who: str) -> Reply:
        with self._lock:
            if self._state not in ("solved", "failed"):
                raise Invalid("discard: no calibration result waits", 409)
            self._state, self._message = "idle", f"result discarded by {who}"
            self._result = None
        return Reply(200, "calibration result discarded")

    def hover(self, point_world: tuple[float, float, float], who: str) -> Reply:
        """Offer the move that holds the TCP HOVER_M above a clicked cloud point; it waits for an
        approval in the Calibrate tab like a calibration pose."""
        if self.active:
            raise Invalid("hover: calibration is running", 409)
        st = self.executor.status()
        if st.busy or st.state in ("fault", "stopped"):
            raise Invalid(f"hover: the arm is {st.state}", 409)
        offered = self.executor.offer_hover(point_world, HOVER_M)
        if isinstance(offered, Refusal):
            raise Invalid(f"hover refused: {offered.reason}", 409)
        with self._lock:
            self._plan_ids.add(offered.id)
            self._waiting = offered
            self._message = f"{offered.category}: approve it below (asked by {who})"
        return Reply(202, f"{offered.category}: waiting for approval", {"plan_id": offered.id})

    def approve_hover(self, plan_id: str, who: str) -> Reply:
        """Approve the hover move (no procedure runs: the executor takes it at once)."""
        with self._lock:
            w = self._waiting
            if w is None or w.id != plan_id:
                raise Invalid(f"approve move: {plan_id} is not the waiting move", 409)
            self._waiting = None
        d = self.executor.approve(plan_id, who)
        if not d.accepted:
            raise Invalid(f"approval refused: {d.reason}", 409)
        with self._lock:
            self._message = f"{w.category}: approved by {who}"
        return Reply(202, f"approved {w.category}")

    def approve_waiting(self, plan_id: str, who: str, rest: bool) -> Reply:
        """The tab's *Approve move*: a procedure's move, or the hover's."""
        if self.active:
            return self.approve(plan_id, who, rest)
        return self.approve_hover(plan_id, who)

    def record_pose(self, who: str) -> Reply:
        """Remember the arm's TCP pose now (moved there with the pendant's freedrive, or by a hover) as a
        taught calibration pose."""
        if self.active:
            raise Invalid("record pose: calibration is running", 409)
        try:
            pose = np.asarray(self.arm.state().tcp_pose, float)
        except DeviceError as e:
            raise Invalid(f"record pose: arm: {e}", 409) from None
        with self._lock:
            if len(self._taught) >= cal.MAX_TAUGHT_POSES:
                raise Invalid(f"record pose: at most {cal.MAX_TAUGHT_POSES} taught poses", 409)
            self._taught.append(kinematics.pose_to_matrix(pose))
            n = len(self._taught)
        return Reply(200, f"taught pose {n} recorded by {who}", {"pose": [round(float(v), 5) for v in pose]})

    def clear_poses(self, who: str) -> Reply:
        with self._lock:
            n, self._taught = len(self._taught), []
        return Reply(200, f"{n} taught poses cleared by {who}")

    def teach_world(
        self,
        c1: tuple[float, float, float],
        c2: tuple[float, float, float],
        length_m: float,
        width_m: float,
        frame: Frame | None,
        background: npt.NDArray[np.bool_] | None,
    ) -> Reply:
        """The world frame from the current frame's floor plane and two clicked, diagonally opposite floor
        corners (world points as the cloud shows them now; `robot.world_frame.from_floor_and_corners`):
        c1 the world's (-x, -y) corner, c2 the (+x, +y) one. The floor is RANSAC's largest plane among the
        frame's background points (`background`: pixels of no object) between the two corners. Waits for
        `accept_world`."""
        from pipeline.filtering import largest_plane
        from robot.world_frame import from_floor_and_corners

        if self.active:
            raise Invalid("teach world: calibration is running", 409)
        if not self.cfg.camera.T_base_camera:
            raise Invalid(
                "teach world: the camera has no calibrated pose yet (camera.T_base_camera): calibrate and "
                "accept it first, so that the cloud is where the robot is",
                409,
            )
        if frame is None or frame.T_world_camera is None:
            raise Invalid("teach world: no frame in world coordinates yet", 409)
        a, b = np.asarray(c1, float), np.asarray(c2, float)
        pts = frame.points_world()
        keep = frame.valid.copy() if background is None else frame.valid & background
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        inset = 0.1 * (hi - lo)
        p = pts[keep]
        inside = np.all((p[:, :2] > lo[:2] + inset[:2]) & (p[:, :2] < hi[:2] - inset[:2]), axis=1)
        near = np.abs(p[:, 2] - 0.5 * (a[2] + b[2])) < 0.05
        floor = p[inside & near]
        if len(floor) < 200:
            raise Invalid(
                f"teach world: only {len(floor)} floor points between the two corners: click the floor's "
                "corners inside the bin (c1 the world's -x -y, c2 the +x +y), with the floor in view",
                409,
            )
        plane = largest_plane(floor, None, self.cfg.filtering, np.random.default_rng(0))
        if plane is None:
            raise Invalid("teach world: no plane found on the floor between the corners", 409)
        T_wb = self.cfg.robot.T_world_base()  # noqa: N806 - a transform's name
        T_bw = np.linalg.inv(T_wb)  # noqa: N806

        def to_base(x: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
            return T_bw[:3, :3] @ x + T_bw[:3, 3]

        try:
            taught = from_floor_and_corners(
                to_base(np.asarray(plane.centroid, float)),
                T_bw[:3, :3] @ np.asarray(plane.normal, float),
                to_base(a),
                to_base(b),
                length_m,
                width_m,
                up=T_bw[:3, :3] @ np.array([0.0, 0.0, 1.0]),
            )
        except UserError as e:
            raise Invalid(f"teach world: {e}", 409) from None
        mm, deg = cal.pose_error(taught.T_world_base, T_wb)
        doc = {
            "T_world_base": [[round(float(v), 6) for v in row] for row in taught.T_world_base],
            "change_mm": round(mm, 2),
            "change_deg": round(deg, 3),
            "floor_points": int(len(floor)),
            **{k: (round(v, 3) if isinstance(v, float) else v) for k, v in taught.report.items()},
        }
        with self._lock:
            self._world = doc
            self._message = (
                f"world frame taught: {mm:.1f} mm / {deg:.2f} deg from the one in use; accept to use it"
            )
        return Reply(200, self._message, doc)

    def accept_world(self, who: str) -> Reply:
        """Use the taught world frame (robot.base_in_world) from now on, and write it to the cell file."""
        with self._lock:
            doc = self._world
        if doc is None:
            raise Invalid("accept world frame: no taught world frame waits (teach one first)", 409)
        where = "this session only (serve was started without --config: nothing to write)"
        if self.config_path is not None:
            try:
                write_matrix(self.config_path, "robot", "base_in_world", doc["T_world_base"])
            except (OSError, UserError) as e:
                raise Invalid(f"accept world frame: cannot write {self.config_path}: {e}", 409) from None
            where = f"robot.base_in_world in {self.config_path}"
        self.cfg.robot.base_in_world = [list(map(float, row)) for row in doc["T_world_base"]]
        apply_camera_pose(self.cfg, self.camera, self.cfg.camera.T_base_camera)  # frames follow the world
        with self._lock:
            self._world = None
            self._message = f"world frame accepted by {who}: {where}"
        return Reply(200, f"world frame accepted: {where}", {"T_world_base": doc["T_world_base"]})

    def discard_world(self, who: str) -> Reply:
        with self._lock:
            if self._world is None:
                raise Invalid("discard world frame: none waits", 409)
            self._world = None
            self._message = f"taught world frame discarded by {who}"
        return Reply(200, "taught world frame discarded")

    # ---- the procedure's thread ------------------------------------------------------------------------

    def _rough_pose(self) -> npt.NDArray[np.float64]:
        believed = self.cfg.camera.T_base_camera
        if believed:
            return np.asarray(believed, float)
        if self.true_camera is not None:
            return self.true_camera()
        raise Invalid(
            "calibrate: set a rough camera.T_base_camera (a tape measure's) in the cell file first: the "
            "poses are aimed with it",
            409,
        )

    def _set(self, **kw: Any) -> None:
        with self._lock:
            for k, v in kw.items():
                setattr(self, f"_{k}", v)
        self.notify()

    def _run(
        self, who: str, rough: npt.NDArray[np.float64] | None, taught: list[npt.NDArray[np.float64]] | None
    ) -> None:
        with self._lock:
            self._approver = who
        try:
            if self.mount_board is not None:
                self.mount_board("tool")
            if taught is not None:
                poses = taught
                self._set(poses=len(poses), message=f"{len(poses)} taught poses")
            else:
                assert rough is not None
                poses = cal.plan_poses(self.cfg, self.arm, rough)
                self._set(poses=len(poses), message=f"{len(poses)} poses planned")
            through = cal.move_through_executor(
                self.executor, self._wait_for_approval, lambda: self._approver
            )
            try:
                run = cal.run_procedure(
                    self.arm,
                    self.camera,
                    self.cfg.calibration,
                    poses,
                    through,
                    self.cfg.camera.max_frame_age_s,
                    on_view=self._on_view,
                )
            finally:
                self._home(who)
            truth = self.true_camera() if self.true_camera is not None else None
            result = cal.result_doc(run, poses, truth)
            self._set(
                state="solved",
                result=result,
                message=(
                    f"{result['poses_used']} poses used: {result['residual_mm']:.2f} mm / "
                    f"{result['residual_deg']:.3f} deg ({result['solver']}); accept to use it"
                ),
            )
        except (UserError, DeviceError, Invalid) as e:
            self._set(state="failed", message=f"calibration ended: {e}", waiting=None)
        except Exception as e:  # noqa: BLE001 - the tab shows any failure; the thread must end cleanly
            self._set(state="failed", message=f"calibration failed: {type(e).__name__}: {e}", waiting=None)
        finally:
            if self.mount_board is not None:
                self.mount_board(None)
            with self._lock:
                self._waiting = None
                if self._state == "running":
                    self._state = "failed"
            self.notify()

    def _home(self, who: str) -> None:
        """Back home at the end (approved like the other moves); a refusal or a stop leaves the arm where
        it is, and the tab says so."""
        if self.executor.status().state in ("fault", "stopped"):
            return
        pose, q = cal.home_pose(self.cfg)
        if np.allclose(self.arm.state().q, q, atol=1e-3):
            return
        with self._lock:
            self._cancel = False  # the way home is offered after a cancel (cancel again: the arm stays)
        plan = self.executor.offer_move(pose, "back home", q_target=q)
        if isinstance(plan, Refusal):
            self._set(message=f"not moved home: {plan.reason}")
            return
        if self._wait_for_approval(plan) and self.executor.approve(plan.id, self._approver).accepted:
            self.executor.wait_idle(120.0)

    def _wait_for_approval(self, plan: PickPlan) -> bool | None:
        """move_through_executor's `approve`: show the move and renew the camera image until an integrator
        decides (True: approved, `_approver` says who), the run is cancelled (False), or the plan expires
        undecided (None: offered again)."""
        with self._lock:
            self._plan_ids.add(plan.id)
            self._waiting, self._approved = plan, None
            auto = self._approve_all and not self._cancel
            self._message = f"{plan.category}: {'moving' if auto else 'approve the move'}"
        self._decided.clear()
        if auto:
            self._set(waiting=None)
            return True
        self.notify()
        decided = True
        while not self._cancel and not self._decided.wait(PREVIEW_S):
            if self.executor.clock() > plan.expires_at:
                decided = False
                break
            self._preview()
        with self._lock:
            ok = self._approved == plan.id and not self._cancel
            self._waiting = None
            self._message = f"{plan.category}: {'moving' if ok else 'not approved'}"
        self.notify()
        if not decided and not self._cancel:
            return None
        return ok

    def _preview(self) -> None:
        try:
            frame = self.camera.capture()
        except Exception as e:  # noqa: BLE001 - a camera failure shows; the procedure's capture decides
            self._set(message=f"camera: {e}")
            return
        self._show(frame, cal.detect_in(frame, cal.Board.from_config(self.cfg.calibration)), "live")

    def _on_view(self, i: int, frame: Frame, view: cal.View | None, so_far: cal.Calibration | None) -> None:
        doc = None
        if so_far is not None:
            best = so_far.best
            doc = {
                "poses_used": len(so_far.used),
                "residual_mm": round(best.rms_mm, 3),
                "residual_deg": round(best.rms_deg, 4),
            }
        with self._lock:
            self._visited = i + 1
            if doc is not None:
                self._so_far = doc
        self._show(frame, view, f"pose {i + 1} of {self._poses}")

    def _show(self, frame: Frame, view: cal.View | None, caption: str) -> None:
        board = cal.Board.from_config(self.cfg.calibration)
        img = cal.draw_view(frame.color, view, board, *cal.camera_matrix(frame), caption=caption)
        h, w = img.shape[:2]
        if w > IMAGE_WIDTH:
            img = cv2.resize(img, (IMAGE_WIDTH, round(h * IMAGE_WIDTH / w)), interpolation=cv2.INTER_AREA)
        with self._lock:
            self._image = img
            self._image_seq += 1
        self.notify()

    def close(self) -> None:
        """Cancel a running procedure and wait for its thread (server shutdown)."""
        with self._lock:
            self._cancel = True
            self._approve_all = False
        self._decided.set()
        if self._thread is not None:
            self._thread.join(timeout=10)


def apply_camera_pose(cfg: CellConfig, camera: Camera, matrix: list[list[float]]) -> None:
    """Use `matrix` as camera.T_base_camera from the next frame on: in the configuration (the simulated
    camera reads it at each frame) and in a real camera's frames (`StreamingCamera.T_world_camera`)."""
    cfg.camera.T_base_camera = [list(map(float, row)) for row in matrix]
    if isinstance(camera, StreamingCamera):
        camera.T_world_camera = cfg.T_world_camera()
