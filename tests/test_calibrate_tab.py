"""The dashboard's hand-eye calibration (`app.control.calibration`, the Calibrate tab) in the simulated cell:
every move waits for an integrator's approval and goes through the executor, picking pauses while it
runs, the result is used and written only when accepted, and the hover check holds the TCP above a point.
"""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from app.auth import Principal
from app.control import commands as cmds
from app.gui.calibrate import CLICKS
from app.gui.status import status_text
from core.config import load_config
from robot import kinematics
from robot.calibration import pose_error
from tests.dashboard_helpers import make_server, wait_for

INGRID = Principal("ingrid", "integrator")
OTTO = Principal("otto", "operator")
POSES = 5


def _configure(cfg):
    cfg.calibration.poses = POSES


@pytest.fixture
def server(tmp_path):
    cell_file = tmp_path / "cell.toml"
    cell_file.write_text("# the integrator's cell file\n[app]\nport = 8080\n")
    s = make_server(tmp_path, configure=_configure, config_path=str(cell_file))
    s.cell_file = cell_file
    yield s
    s.close()


def _calib(server):
    return server.controller.calibration.view()


def _wait_move(server, timeout=60.0):
    wait_for(
        lambda: _calib(server).waiting is not None or _calib(server).state != "running",
        timeout,
        lambda: f"a move to approve ({_calib(server).message})",
    )
    return _calib(server).waiting


def test_calibration_waits_for_each_approval_pauses_picking_and_writes_only_when_accepted(server):
    c = server.controller
    frame_before = c.snapshot().frame_id
    assert c.submit(cmds.StartCalibration(), OTTO).code == 403  # integrators only
    r = c.submit(cmds.StartCalibration(), INGRID)
    assert r.code == 202, r
    move = _wait_move(server)
    assert move is not None and move["label"] == f"calibration pose 1 of {POSES}"
    # Nothing moves without the approval; the move is not a pick: the Pick tab's approval is refused.
    q0 = np.asarray(c.executor.arm.state().q, float)
    wait_for(lambda: _calib(server).image is not None, 10, "the live camera image")
    assert np.allclose(c.executor.arm.state().q, q0)
    r = c.submit(cmds.Approve(move["plan_id"]), OTTO)
    assert r.code == 409 and "Calibrate tab" in r.message, r
    assert c.submit(cmds.Capture(), OTTO).code == 409  # the calibration owns the camera
    assert "**CALIBRATING**" in status_text(c.status(), c.snapshot())
    assert c.snapshot().plan is None and "calibration" in (c.snapshot().refusal or "")
    # The first approval by hand, then the rest of the run at once.
    assert c.submit(cmds.ApproveMove(move["plan_id"]), INGRID).code == 202
    wait_for(lambda: _calib(server).visited >= 1, 60, "the first pose")
    assert not np.allclose(c.executor.arm.state().q, q0, atol=1e-3)
    move = _wait_move(server)
    assert move is not None and move["label"].startswith("calibration pose 2")
    assert c.submit(cmds.ApproveMove(move["plan_id"], rest=True), INGRID).code == 202
    wait_for(lambda: _calib(server).state != "running", 180, lambda: _calib(server).message)
    v = _calib(server)
    assert v.state == "solved", v.message
    res = v.result
    assert res["poses_used"] >= 3 and len(res["per_pose"]) == res["poses_used"]
    assert res["error_vs_truth_mm"] < 2.0 and res["error_vs_truth_deg"] < 0.3, res
    assert v.so_far is not None and v.so_far["poses_used"] >= 3
    # Back home, and no pick statistics from the moves.
    np.testing.assert_allclose(c.executor.arm.state().q, server.cfg.robot.home_q, atol=1e-3)
    assert c.stats.to_json()["attempts"] == 0
    # Not used and not written before it is accepted.
    assert "T_base_camera" not in server.cell_file.read_text()
    assert not server.cfg.camera.T_base_camera
    assert c.submit(cmds.AcceptCalibration(), OTTO).code == 403
    r = c.submit(cmds.AcceptCalibration(), INGRID)
    assert r.ok, r
    text = server.cell_file.read_text()
    assert text.startswith("# the integrator's cell file") and tomllib.loads(text)["app"]["port"] == 8080
    stored = np.asarray(load_config(server.cell_file).camera.T_base_camera)
    np.testing.assert_allclose(stored, res["T_base_camera"], atol=1e-5)
    # The next frame carries the calibrated pose, and picking goes on.
    wait_for(lambda: c.snapshot().frame_id > frame_before, 30, "a new frame after the calibration")
    frame = c.snapshot().frame
    calibrated = server.cfg.robot.T_world_base() @ stored
    np.testing.assert_allclose(frame.T_world_camera, calibrated, atol=1e-9)
    mm, deg = pose_error(calibrated, server.cfg.robot.T_world_base() @ server.cell.true_camera())
    assert mm < 2.0 and deg < 0.3
    assert c.snapshot().plan is not None or c.snapshot().refusal, "picking offers again"


def test_stop_ends_the_calibration_and_an_unapproved_move_never_runs(server):
    c = server.controller
    assert c.submit(cmds.StartCalibration(), INGRID).code == 202
    move = _wait_move(server)
    q0 = np.asarray(c.executor.arm.state().q, float)
    assert c.submit(cmds.Stop(), OTTO).ok
    wait_for(lambda: not c.calibration.active, 30, "the calibration to end")
    v = _calib(server)
    assert v.state == "failed" and "not approved" in v.message, v.message
    assert np.allclose(c.executor.arm.state().q, q0)
    # The stopped plan can no longer be approved.
    assert c.submit(cmds.ApproveMove(move["plan_id"]), INGRID).code == 409
    assert c.submit(cmds.AcceptCalibration(), INGRID).code == 409  # nothing to accept
    assert c.submit(cmds.DiscardCalibration(), INGRID).ok


def test_calibration_is_refused_outside_manual_mode_and_twice(server):
    c = server.controller
    assert c.submit(cmds.SetMode("automatic"), OTTO).ok
    r = c.submit(cmds.StartCalibration(), INGRID)
    assert r.code == 409 and "manual" in r.message
    assert c.submit(cmds.SetMode("manual"), OTTO).ok
    started = False
    if c.executor.status().busy:  # automatic mode picked at once: not while a pick runs
        r = c.submit(cmds.StartCalibration(), INGRID)
        if r.code == 409:
            assert "start when it is idle" in r.message
            assert c.executor.wait_idle(60)
        else:  # the pick ended between the two calls (a clean clone's run met this): it starts
            assert r.code == 202, r
            started = True
    if not started:
        assert c.submit(cmds.StartCalibration(), INGRID).code == 202
    r = c.submit(cmds.StartCalibration(), INGRID)
    assert r.code == 409 and "already running" in r.message
    assert c.submit(cmds.CancelCalibration(), INGRID).ok
    wait_for(
        lambda: (
            _calib(server).state != "running" or (_calib(server).waiting or {}).get("label") == "back home"
        ),
        30,
        lambda: _calib(server).message,
    )
    move = _calib(server).waiting
    if move is not None:  # the pick left the arm away from home: the way home is offered; cancel it too
        assert move["label"] == "back home"
        q = np.asarray(c.executor.arm.state().q, float)
        assert c.submit(cmds.CancelCalibration(), INGRID).ok
        wait_for(lambda: _calib(server).state != "running", 30, lambda: _calib(server).message)
        assert np.allclose(c.executor.arm.state().q, q)
    assert _calib(server).state == "failed" and c.submit(cmds.CancelCalibration(), INGRID).code == 409


def test_hover_holds_the_tcp_10_mm_above_the_clicked_point(server):
    c = server.controller
    point = (0.02, -0.01, 0.03)
    assert c.submit(cmds.Hover(point), OTTO).code == 403
    with pytest.raises(cmds.Invalid):
        cmds.Hover((0.0, math.nan, 0.0))
    r = c.submit(cmds.Hover(point), INGRID)
    assert r.code == 202, r
    plan_id = r.data["plan_id"]
    assert c.submit(cmds.Approve(plan_id), OTTO).code == 409  # not a pick
    assert c.submit(cmds.ApproveMove(plan_id), INGRID).code == 202
    _wait_outcome(c, plan_id)
    tcp_w = server.cfg.robot.T_world_base() @ kinematics.pose_to_matrix(c.executor.arm.state().tcp_pose)
    np.testing.assert_allclose(tcp_w[:3, 3], np.add(point, (0.0, 0.0, 0.010)), atol=1e-3)
    assert tcp_w[2, 2] < -0.999  # pointing straight down
    r = c.submit(cmds.Hover((0.9, 0.0, 0.03)), INGRID)
    assert r.code == 409 and "outside_workspace" in r.message


def _wait_outcome(c, plan_id: str) -> None:
    """Wait for the move `plan_id` to end, and check that it succeeded (a pick's plan may be offered at once
    after it, so the executor's state alone does not say)."""

    def ended():
        out = c.executor.status().last_outcome
        return out is not None and out.plan_id == plan_id

    wait_for(ended, 60, lambda: c.executor.state)
    assert c.executor.status().last_outcome.success, c.executor.status().last_outcome


def _press(button) -> None:
    for cb in button._impl.update_cb:  # noqa: SLF001 - buttons have no value; run their callbacks
        cb(None)


def test_the_calibrate_tab_is_an_integrators_and_shows_the_run(server):
    dash, c = server.dashboard, server.controller
    gui = dash.server.gui
    assert dash.add_panel(Principal("otto", "operator"), gui).calibrate is None
    p = dash.add_panel(INGRID, gui)
    tab = p.calibrate
    assert tab is not None and tab.approve.disabled and tab.accept.disabled
    _press(tab.start)
    assert p.last_reply.code == 202, p.last_reply
    wait_for(lambda: tab.shown_plan_id is not None, 60, "the first move in the tab")
    assert "calibration pose 1" in tab.move_md.content and not tab.approve.disabled
    wait_for(lambda: tab.image_seq > 0, 10, "the camera image in the tab")
    assert tab.image.image.shape[1] == 480
    _press(tab.approve_rest)
    assert p.last_reply.code == 202, p.last_reply
    wait_for(lambda: not tab.accept.disabled, 180, lambda: tab.state_md.content)
    assert "| pose | mm | deg |" in tab.result_md.content and "simulator's camera" in tab.result_md.content
    assert str(server.cell_file) in tab.result_md.content
    _press(tab.accept)
    assert p.last_reply.ok and "T_base_camera" in server.cell_file.read_text()
    wait_for(lambda: tab.accept.disabled, 10, "accept to be spent")
    # The hover check: armed, the next click in the cloud offers the move; approved from the tab.
    tab.click_does.value = CLICKS[1]
    wait_for(lambda: dash.scene.cloud is not None, 30, "a cloud")
    target = dash.scene.cloud.points[len(dash.scene.cloud.points) // 2].astype(float)
    p.clicked(target + [0.0, 0.0, 0.5], [0.0, 0.0, -1.0])
    assert p.last_reply.code == 202 and tab.click_does.value == CLICKS[0], p.last_reply
    wait_for(lambda: tab.shown_plan_id is not None, 10, "the hover move in the tab")
    assert "hover 10 mm" in tab.move_md.content
    hover_id = tab.shown_plan_id
    _press(tab.approve)
    assert p.last_reply.code == 202, p.last_reply
    _wait_outcome(c, hover_id)


def test_the_calibration_api_roles_and_a_run_by_script(server):
    import httpx

    from tests.dashboard_helpers import PASSWORDS

    def login(user):
        c = httpx.Client(base_url=server.url, timeout=30)
        assert c.post("/api/login", json={"name": user, "password": PASSWORDS[user]}).status_code == 200
        return c

    vera, otto, ingrid = login("vera"), login("otto"), login("ingrid")
    doc = vera.get("/api/calibration").json()
    assert doc["state"] == "idle" and doc["config_file"] == str(server.cell_file)
    assert otto.post("/api/calibration/start", json={}).status_code == 403
    assert otto.post("/api/calibration/hover", json={"point": [0, 0, 0.05]}).status_code == 403
    r = ingrid.post("/api/calibration/start", json={"approve_all": True})
    assert r.status_code == 202, r.text
    wait_for(lambda: ingrid.get("/api/calibration").json()["state"] != "running", 180, "the unattended run")
    doc = ingrid.get("/api/calibration").json()
    assert doc["state"] == "solved", doc["message"]
    assert doc["result"]["error_vs_truth_mm"] < 2.0 and doc["result"]["error_vs_truth_deg"] < 0.3
    assert vera.get("/api/status").json()["calibration"]["state"] == "solved"
    assert ingrid.post("/api/calibration/discard").status_code == 200
    assert ingrid.post("/api/calibration/accept").status_code == 409  # discarded: nothing to accept
    assert "T_base_camera" not in server.cell_file.read_text()


def test_the_world_frame_taught_from_two_clicked_floor_corners_recovers_the_base(server):
    """The cell file's base_in_world is off by 3 cm and 2 deg (the camera's pose in the base is right): the
    cloud shows the bin where that wrong world puts it; the integrator clicks its floor's two opposite
    corners there, and the taught frame is the true one."""
    from scipy.spatial.transform import Rotation

    c, cfg = server.controller, server.cfg
    true_wb = cfg.robot.T_world_base()
    assert c.submit(cmds.TeachWorld((-0.29, -0.19, 0.0), (0.29, 0.19, 0.0), 0.58, 0.38), INGRID).code == 409
    cfg.camera.T_base_camera = server.cell.true_camera().tolist()  # as an accepted calibration leaves it
    wrong = true_wb.copy()
    wrong[:3, :3] = Rotation.from_euler("z", 2.0, degrees=True).as_matrix()
    wrong[:3, 3] += (0.03, -0.01, 0.0)
    cfg.robot.base_in_world = wrong.tolist()
    assert c.submit(cmds.Capture(), OTTO).ok
    shown = wrong @ np.linalg.inv(true_wb)  # true world -> the world the cloud is drawn in
    c1, c2 = (shown @ [-0.29, -0.19, 0.0, 1.0])[:3], (shown @ [0.29, 0.19, 0.0, 1.0])[:3]
    assert c.submit(cmds.TeachWorld(tuple(c1), tuple(c2), 0.58, 0.38), OTTO).code == 403
    r = c.submit(cmds.TeachWorld(tuple(c1), tuple(c2), 0.58, 0.38), INGRID)
    assert r.ok, r
    taught = np.asarray(r.data["T_world_base"])
    mm, deg = pose_error(taught, true_wb)
    assert mm < 3.0 and deg < 0.5, (mm, deg, r.data)
    print(f"world frame taught: {mm:.2f} mm / {deg:.3f} deg from the truth; {r.data}")
    assert r.data["change_mm"] > 20 and "base_in_world" not in server.cell_file.read_text()
    assert c.submit(cmds.AcceptWorld(), OTTO).code == 403
    assert c.submit(cmds.AcceptWorld(), INGRID).ok
    np.testing.assert_allclose(load_config(server.cell_file).robot.T_world_base(), taught, atol=1e-5)
    np.testing.assert_allclose(cfg.robot.T_world_base(), taught, atol=1e-5)
    # The next frame is drawn in the taught world: the floor's corner is where the true one is.
    wait_for(
        lambda: c.snapshot().frame_id > 0 and c.snapshot().frame.T_world_camera is not None, 30, "a frame"
    )
    assert c.submit(cmds.Capture(), OTTO).ok
    np.testing.assert_allclose(
        c.snapshot().frame.T_world_camera, taught @ np.asarray(cfg.camera.T_base_camera), atol=1e-9
    )
    assert c.submit(cmds.AcceptWorld(), INGRID).code == 409  # spent


def test_a_run_over_poses_the_integrator_recorded(server):
    """The arm brought to four poses (as freedrive on the pendant would; here through the executor), each
    recorded in the tab; the run visits exactly those."""
    from robot import calibration as cal

    c, ex = server.controller, server.controller.executor
    r = c.submit(cmds.StartCalibration(taught=True), INGRID)
    assert r.code == 409 and "at least 3" in r.message
    wanted = cal.plan_poses(server.cfg, ex.arm, server.cell.true_camera())[:4]
    for i, t in enumerate(wanted):
        plan = ex.offer_move(kinematics.matrix_to_pose(t), f"teach {i}")
        assert ex.approve(plan.id, "ingrid").accepted and ex.wait_idle(60)
        assert c.submit(cmds.RecordPose(), OTTO).code == 403
        assert c.submit(cmds.RecordPose(), INGRID).ok
    taught = _calib(server).taught
    assert len(taught) == 4
    np.testing.assert_allclose(taught[2][:3], kinematics.matrix_to_pose(wanted[2])[:3], atol=1e-3)
    assert c.submit(cmds.StartCalibration(approve_all=True, taught=True), INGRID).code == 202
    wait_for(lambda: _calib(server).state != "running", 180, lambda: _calib(server).message)
    v = _calib(server)
    assert v.state == "solved", v.message
    assert v.poses == 4 and v.result["poses_used"] + v.result["poses_without_board"] <= 4
    assert v.result["error_vs_truth_mm"] < 2.0 and v.result["error_vs_truth_deg"] < 0.3, v.result
    assert c.submit(cmds.ClearPoses(), INGRID).ok and not _calib(server).taught
