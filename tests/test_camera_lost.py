"""CAMERA LOST: a camera that stops delivering shows in the dashboard within 2 s, with the reason; no plan is
offered and no approval accepted until frames flow again, and the camera comes back by itself.

Two cameras that stop: the simulated camera told to stop (`SimCamera.stop_delivering`: its `health()` says
lost and `capture()` raises), and a stand-in for a real backend whose `capture()` raises DeviceError while
its health, which only knows what the last capture saw, still says ok (the controller's probe capture finds
it). Both are measured from a controller that is not busy drawing a frame (the first frame's drawing takes
seconds on a loaded machine, and the status is drawn by the same thread).
"""

from __future__ import annotations

import time

import pytest

from app.control import commands as cmds
from app.gui.status import status_text
from app.server import DashboardServer, build_cell
from robot.interfaces import Camera, CameraHealth, DeviceError
from tests.dashboard_helpers import TOKEN, dashboard_config, wait_for

pytestmark = pytest.mark.slow


class UnpluggableCamera(Camera):
    """The cell's camera behind a cable: while `unplugged`, `capture()` raises DeviceError."""

    def __init__(self, inner: Camera) -> None:
        self.inner = inner
        self.unplugged = False

    def connect(self) -> None:
        self.inner.connect()

    def disconnect(self) -> None:
        self.inner.disconnect()

    @property
    def is_connected(self) -> bool:
        return self.inner.is_connected

    def health(self) -> CameraHealth:
        """As a real backend's: ok, with the time of the last frame, until a capture fails."""
        return self._health

    _health = CameraHealth("ok")

    def capture(self):
        if self.unplugged:
            self._health = CameraHealth("lost", "camera lost: usb: no frame within 1 s (reconnecting)")
            raise DeviceError(self._health.reason)
        frame = self.inner.capture()
        self._health = CameraHealth("ok", last_frame_monotonic=time.monotonic())
        return frame


def _server(tmp_path, wrap: bool) -> tuple[DashboardServer, object]:
    cfg = dashboard_config(tmp_path)
    cell = build_cell(cfg, level="easy", seed=1, n_objects=4, time_scale=0.0)
    if wrap:
        cell.camera = UnpluggableCamera(cell.camera)
    server = DashboardServer(
        cfg, cell, host="127.0.0.1", port=0, token=TOKEN, camera_period_s=0.5, ground_truth_masks=True
    )
    server.start()
    return server, cell.camera


@pytest.mark.parametrize("camera", ["sim told to stop", "capture raises"])
def test_camera_lost_shows_within_2s_blocks_plans_and_recovers(tmp_path, camera):
    server, cam = _server(tmp_path, wrap=camera == "capture raises")
    c = server.controller
    try:
        wait_for(lambda: c.snapshot().plan is not None, 90, "a plan on the first frames")
        plan = c.snapshot().plan
        assert c.submit(cmds.SetMode("manual"), None).ok  # answered once the first frame is drawn

        t0 = time.monotonic()
        if camera == "capture raises":
            cam.unplugged = True
        else:
            cam.stop_delivering("unplugged")

        def lost_on_screen() -> bool:
            text = server.dashboard.status.status_md.content
            return c.status()["camera"]["state"] == "lost" and "**CAMERA LOST**" in text

        wait_for(lost_on_screen, 2.0, lambda: f"CAMERA LOST within 2 s: {c.status()['camera']}")
        shown_s = time.monotonic() - t0
        reason = c.status()["camera"]["lost"]
        assert reason.startswith("camera lost: ") and "(reconnecting)" in reason
        assert reason in server.dashboard.status.status_md.content.replace("\\", "")
        # The plan that was waiting is withdrawn, nothing is offered, and no approval is accepted.
        wait_for(lambda: c.snapshot().plan is None and c.executor.status().offered is None, 2.0, "withdrawal")
        r = c.submit(cmds.Approve(plan.id), None)
        assert r.code == 409 and "CAMERA LOST" in r.message, r
        assert c.snapshot().refusal.startswith("CAMERA LOST: camera lost: ")
        assert c.submit(cmds.SetTarget(None), None).ok and c.executor.status().offered is None
        time.sleep(1.2)  # retries of the capture fail meanwhile, and still nothing is offered
        assert c.executor.status().offered is None and c.stats.attempts == 0

        # Frames flow again: the cell takes a new frame by itself and offers a plan that can be approved.
        if camera == "capture raises":
            cam.unplugged = False
        else:
            cam.resume()
        wait_for(lambda: c.status()["camera"]["state"] == "ok", 5.0, "the camera back")
        assert "CAMERA LOST" not in status_text(c.status(), c.snapshot())
        wait_for(lambda: c.snapshot().plan is not None, 60, "a fresh plan")
        fresh = c.snapshot().plan
        assert fresh.id != plan.id and fresh.frame_id > plan.frame_id
        assert c.submit(cmds.Approve(fresh.id), None).code == 202
        print(f"CAMERA LOST shown after {shown_s:.2f} s ({camera})")
    finally:
        server.close()


def test_the_executor_refuses_while_its_camera_is_lost():
    """The executor's own gate, independent of the dashboard: its camera's health must be ok to offer or
    approve, and an offered plan is withdrawn by the executor thread when the camera is lost."""
    from core.config import CellConfig
    from pipeline.ranking import single_point_ranking
    from robot.executor import Executor
    from robot.kinematic_arm import InstantGripper, KinematicArm
    from robot.planning import PickPlan, Refusal
    from sim.cell import SimCamera

    cfg = CellConfig()
    arm = KinematicArm(cfg.robot.home_q, cfg.robot.tool_offset_m, speedup=50.0)
    arm.connect()
    cam = SimCamera(cell=None)  # type: ignore[arg-type]  # health only: nothing is rendered
    cam.connect()
    with Executor(arm, InstantGripper(), cfg, camera=cam) as ex:
        plan = ex.offer(single_point_ranking((0.05, 0.02, 0.06), (0, 0, 1)), 1, 1)
        assert isinstance(plan, PickPlan)
        cam.stop_delivering("frozen timestamps")
        r = ex.offer(single_point_ranking((0.05, 0.02, 0.06), (0, 0, 1)), 1, 1)
        assert isinstance(r, Refusal) and r.reason == (
            "camera_lost: the camera is lost (camera lost: sim: frozen timestamps (reconnecting))"
        )
        wait_for(lambda: ex.status().offered is None, 2.0, "the executor to withdraw the plan")
        assert [e.reason for e in ex.events() if e.plan_id == plan.id][-1] == (
            "withdrawn: the camera is lost (camera lost: sim: frozen timestamps (reconnecting))"
        )
        assert not ex.approve(plan.id, "alice").accepted
        cam.resume()
        again = ex.offer(single_point_ranking((0.05, 0.02, 0.06), (0, 0, 1)), 1, 2)
        assert isinstance(again, PickPlan) and ex.approve(again.id, "alice").accepted
        assert ex.wait_idle(10.0) and ex.state == "done"
    assert cam.health().reconnects == 1


def test_the_realsense_backend_in_the_dashboard_loses_its_stream_and_reconnects(tmp_path):
    """The real RealSense backend (librealsense playing back a recording through `rs.pipeline`) as the
    dashboard's camera: when the recording ends the stream stops, CAMERA LOST shows within 2 s with the
    backend's own reason, and the backend reopens the stream by itself."""
    from robot.cameras.recorder import Geometry, record, scene

    g = Geometry()
    depths, colors = scene(g, 40)
    rec = record(tmp_path / "bin.db3", depths, colors, g, serial="SW0777")
    cfg = dashboard_config(tmp_path)
    cfg.camera.backend = "realsense"
    cfg.camera.playback_file = str(rec.path)
    cfg.camera.frame_timeout_s = 0.5
    cell = build_cell(cfg, level="easy", seed=1, n_objects=1, time_scale=0.0)
    server = DashboardServer(cfg, cell, host="127.0.0.1", port=0, token=TOKEN, camera_period_s=0.2)
    server.start()
    c = server.controller
    try:
        wait_for(lambda: c.snapshot().frame is not None, 60, "a frame from the playback")
        assert c.snapshot().frame.meta["source"] == "realsense-playback"
        assert c.snapshot().frame.meta["serial"] == "SW0777"

        def lost_on_screen() -> bool:
            return c.status()["camera"]["state"] == "lost" and "**CAMERA LOST**" in (
                server.dashboard.status.status_md.content
            )

        # 40 frames at 30 fps: the recording ends after about 1.3 s of playback.
        wait_for(
            lost_on_screen, 20.0, lambda: f"CAMERA LOST at the end of the recording: {c.status()['camera']}"
        )
        shown = time.monotonic()
        last_frame = cell.camera.health().last_frame_monotonic
        assert last_frame is not None and shown - last_frame < 2.0, shown - last_frame
        reason = c.status()["camera"]["lost"]
        assert reason == "camera lost: realsense SW0777: no frame within 0.5 s (reconnecting)", reason
        assert c.executor.status().offered is None
        # The backend reopens the stream by itself (here the file plays again): frames flow, the loss clears.
        wait_for(lambda: c.status()["camera"]["state"] == "ok", 10.0, "the stream back")
        assert cell.camera.health().reconnects >= 1
    finally:
        server.close()
