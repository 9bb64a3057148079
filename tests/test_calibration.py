"""Hand-eye calibration: the solvers on synthetic poses with noise (a known X recovered), outliers, the
pose generators, the printable board, taught pose files, and the whole procedure in the simulated cell with
its sensor noise (eye-to-hand, eye-in-hand with the sim's wrist camera, taught poses)."""

from __future__ import annotations

import json
import math
import time

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from app.cli import main
from core.config import CalibrationConfig, CellConfig, load_config
from robot import calibration as cal


def _rigid(rng: np.random.Generator, t_sigma: float, deg: float) -> np.ndarray:
    return cal._mat(
        Rotation.from_rotvec(rng.normal(0, math.radians(deg), 3)).as_matrix(), rng.normal(0, t_sigma, 3)
    )


def synthetic(mode: str, n: int = 15, noise_mm: float = 0.5, noise_deg: float = 0.1, seed: int = 0):
    """Robot poses spread over a cone, the true X and Y, and the board views they imply, with noise."""
    rng = np.random.default_rng(seed)
    x = cal._mat(Rotation.from_euler("xyz", [178, 3, 91], degrees=True).as_matrix(), [0.05, 0.5, 0.52])
    y = cal._mat(Rotation.from_euler("xyz", [2, -1, 5], degrees=True).as_matrix(), [-0.14, -0.25, 0.01])
    if mode == "eye-in-hand":
        x = cal._mat(Rotation.from_euler("xyz", [0, 0, 90], degrees=True).as_matrix(), [0.03, -0.06, 0.05])
        y = cal._mat(Rotation.from_euler("xyz", [180, 0, 10], degrees=True).as_matrix(), [-0.1, 0.45, 0.0])
    tools, views = [], []
    for tilt, azimuth, roll in cal.spread_directions(n, 30, 45):
        axis = np.array([math.cos(azimuth), math.sin(azimuth), 0.0])
        r = (
            Rotation.from_rotvec([math.pi, 0, 0])
            * Rotation.from_rotvec(axis * tilt)
            * Rotation.from_rotvec([0, 0, roll])
        )
        tool = cal._mat(r.as_matrix(), [rng.normal(0, 0.03), 0.5 + rng.normal(0, 0.03), 0.3])
        a = tool if mode == "eye-to-hand" else cal._inv(tool)
        views.append(cal._inv(x) @ a @ y @ _rigid(rng, noise_mm / 1000, noise_deg))
        tools.append(tool)
    return tools, views, x


@pytest.mark.parametrize("mode", ["eye-to-hand", "eye-in-hand"])
def test_a_known_transform_is_recovered_exactly_without_noise(mode):
    tools, views, x = synthetic(mode, noise_mm=0.0, noise_deg=0.0)
    c = cal.solve(mode, tools, views, cal.Board())
    mm, deg = cal.pose_error(c.best.X, x)
    assert mm < 1e-3 and deg < 1e-4
    assert c.best.rms_mm < 1e-3 and len(c.used) == 15 and c.dropped == []
    assert {"TSAI", "PARK", "HORAUD", "SHAH"} <= set(c.solvers)  # both OpenCV families ran


@pytest.mark.parametrize("mode", ["eye-to-hand", "eye-in-hand"])
def test_noisy_poses_give_about_a_millimetre(mode):
    errors = []
    for seed in range(5):
        tools, views, x = synthetic(mode, seed=seed)
        c = cal.solve(mode, tools, views, cal.Board())
        errors.append(cal.pose_error(c.best.X, x))
        # The kept solution has the smallest residual of all those compared.
        assert c.best.rms_mm == pytest.approx(min(mm for mm, _ in c.solvers.values()))
    mm, deg = np.median(np.array(errors), axis=0)
    assert mm < 2.0 and deg < 0.3, errors  # cameras.md: about 1 to 1.5 mm, 0.12 deg with 0.5 mm / 0.1 deg


def test_an_outlier_pose_is_dropped():
    tools, views, x = synthetic("eye-to-hand", noise_mm=0.2, noise_deg=0.05)
    views[4] = views[4] @ cal._mat(np.eye(3), [0.02, 0.0, 0.0])  # the board slipped 2 cm in one view
    c = cal.solve("eye-to-hand", tools, views, cal.Board())
    assert 4 in c.dropped and 4 not in c.used
    assert cal.pose_error(c.best.X, x)[0] < 1.5


def test_too_few_poses_are_refused():
    tools, views, _ = synthetic("eye-to-hand", n=2)
    with pytest.raises(cal.UserError, match="at least 3"):
        cal.solve("eye-to-hand", tools, views, cal.Board())


def test_generated_poses_fill_the_cone_with_rotation_spread():
    cfg = CalibrationConfig(poses=15, cone_deg=30, roll_deg=45, distance_m=0.33)
    board = cal.Board()
    cam = cal._mat(np.diag([1.0, -1.0, -1.0]), [0.0, 0.5, 0.5])  # looking down, 0.5 m up
    mount = cal.T_tool_board_nominal(cfg, board)
    poses = cal.generate_poses(cfg, board, cam, mount, lambda t: True)
    assert len(poses) == 15
    assert cal.median_rotation_between_deg(poses) >= 25  # cameras.md: aim for about 30 degrees or more
    for tool in poses:
        board_pose = tool @ mount
        seen = cal._inv(cam) @ board_pose
        centre = seen @ np.append(board.centre, 1.0)
        assert centre[:3] == pytest.approx([0, 0, 0.33], abs=1e-9)  # the board centre on the line of sight
        assert math.degrees(math.acos(seen[2, 2])) <= 30 + 1e-6  # normal within the cone
    some = cal.generate_poses(cfg, board, cam, mount, lambda t: t[0, 3] > 0)  # half the cone unreachable
    assert len(some) == 15 and all(t[0, 3] > 0 for t in some)


def test_the_printable_board(tmp_path, capsys):
    png, pdf = tmp_path / "board.png", tmp_path / "board.pdf"
    assert main(["calibrate", "board", "--out", str(png)]) == 0
    assert main(["calibrate", "board", "--out", str(pdf)]) == 0
    out = capsys.readouterr().out
    assert "ChArUco 7x5 squares of 40.0 mm" in out and "300 x 220 mm at 300 dpi" in out
    img = cv2.imread(str(png), cv2.IMREAD_GRAYSCALE)
    assert img.shape == (round(220 / 25.4 * 300), round(300 / 25.4 * 300))  # 280 x 200 mm + 10 mm margins
    assert b"pHYs" in png.read_bytes()[:100]
    board = cal.Board()
    corners, ids, _, _ = cv2.aruco.CharucoDetector(board.cv()).detectBoard(img)
    assert ids is not None and len(ids) == 24
    data = pdf.read_bytes()
    assert data.startswith(b"%PDF-1.4") and b"/MediaBox [0 0 850.394 623.622]" in data  # 300 x 220 mm in pt
    assert main(["calibrate", "board", "--out", str(tmp_path / "board.svg")]) == 2
    assert capsys.readouterr().err.startswith("error: --out")


@pytest.mark.slow
def test_calibration_in_the_simulated_cell_recovers_the_camera(tmp_path, capsys):
    cell_file = tmp_path / "cell.toml"
    cell_file.write_text('# my cell\n[camera]\nheight_m = 0.5\n\n[robot]\nhost = "127.0.0.1"\n')
    assert main(["calibrate", "--config", str(cell_file), "--json", "--write"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["error_vs_truth_mm"] < 2.0 and result["error_vs_truth_deg"] < 0.3, result
    assert result["poses_used"] >= 12 and result["residual_mm"] < 1.0
    assert set(result) >= {"T_base_camera", "residual_mm", "residual_deg", "poses_used"}
    cfg = load_config(cell_file)
    assert "# my cell" in cell_file.read_text() and cfg.robot.host == "127.0.0.1"
    np.testing.assert_allclose(cfg.camera.T_base_camera, result["T_base_camera"], atol=1e-6)
    t_wc = cfg.T_world_camera()
    assert t_wc is not None and t_wc[:3, 3] == pytest.approx([0.0, 0.0, 0.5], abs=0.002)


@pytest.mark.slow
def test_the_sim_renders_the_board_where_it_is():
    from sim.cell import SimCell

    cfg = CellConfig()
    cell = SimCell(cfg, heap=[], time_scale=0.0)
    try:
        cell.camera.connect()
        board = cal.Board.from_config(cfg.calibration)
        assert (
            cal.detect(cell.camera.capture().color, board, *cal.camera_matrix(cell.camera.capture())) is None
        )
        cell.mount_board("floor")  # eye-in-hand's board, on the bin floor
        frame = cell.camera.capture()
        view = cal.detect(frame.color, board, *cal.camera_matrix(frame))
        assert view is not None and view.corners == 24
        truth = np.linalg.inv(cell.T_world_camera()) @ cell.T_world_board()
        mm, deg = cal.pose_error(view.T_cam_board, truth)
        assert mm < 1.0 and deg < 0.2
    finally:
        cell.close()


@pytest.mark.slow
def test_calibrate_moves_the_ur_emulator_through_the_executor(tmp_path, capsys, fake_ur):
    """The real ur_rtde client on the fake-ur emulator; the simulated camera renders the board where the
    emulator's arm holds it. Every move went to the controller as the executor's capped moveJ."""
    ur = fake_ur(speed=10.0)
    cell_file = tmp_path / "cell.toml"
    cell_file.write_text(
        f'[robot]\nbackend = "ur5e"\nhost = "{ur.host}"\n[gripper]\nbackend = "robotiq"\nhost = "{ur.host}"\n'
    )
    assert main(["calibrate", "--config", str(cell_file), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["arm"] == "ur5e" and result["approved_by"] == "calibrate --json (unattended)"
    assert result["error_vs_truth_mm"] < 2.0 and result["error_vs_truth_deg"] < 0.3, result
    moves = ur.query("moves")
    visited = result["poses_used"] + result["poses_dropped"] + result["poses_without_board"]
    assert len(moves) == visited + 1  # and back home
    assert all(m["type"] == "moveJ" and m["result"] == "done" and m["asynchronous"] for m in moves)
    assert max(m["speed"] for m in moves) <= CellConfig().robot.max_joint_speed
    np.testing.assert_allclose(moves[-1]["target"], CellConfig().robot.home_q, atol=1e-3)


def test_calibrate_without_json_asks_a_person(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("sys.stdin.isatty", lambda: False)
    assert main(["calibrate"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: calibrate: without --json every move waits for a person's `y`")


def test_a_calibration_move_is_a_plan_checked_like_a_pick():
    from robot import kinematics
    from robot.executor import Executor
    from robot.kinematic_arm import InstantGripper, KinematicArm
    from robot.planning import PickPlan, Refusal

    cfg = CellConfig()
    arm = KinematicArm(cfg.robot.home_q, cfg.robot.tool_offset_m, speedup=50.0)
    arm.connect()
    t_bw = np.linalg.inv(cfg.robot.T_world_base())
    down = np.diag([1.0, -1.0, -1.0])

    def pose(x: float, y: float, z: float) -> np.ndarray:  # TCP pointing down at a world position
        return kinematics.matrix_to_pose(t_bw @ cal._mat(down, [x, y, z]))

    with Executor(arm, InstantGripper(), cfg) as ex:
        low = ex.offer_move(pose(0.0, 0.0, 0.1), "calibration pose 1 of 3")
        assert isinstance(low, Refusal) and low.reason.startswith(
            "walls: the target puts the TCP at z = 0.100"
        )
        assert low.reason.endswith("(calibration pose 1 of 3)")
        far = ex.offer_move(pose(0.0, 1.2, 0.3), "calibration pose 2 of 3")
        assert isinstance(far, Refusal) and far.reason.startswith("no_ik: target pose unreachable")
        plan = ex.offer_move(pose(0.05, 0.0, 0.3), "calibration pose 3 of 3")
        assert (
            isinstance(plan, PickPlan)
            and plan.kind == "move"
            and [w.name for w in plan.waypoints] == ["move"]
        )
        time.sleep(0.1)
        assert arm.moves == []  # nothing moves before the approval
        arm.safe = lambda p: False  # the controller's safety limits changed after the offer
        assert ex.approve(plan.id, "ingrid").accepted and ex.wait_idle(5.0)
        assert ex.state == "failed" and arm.moves == []
        assert ex.events()[-1].reason.startswith("refused at execution: safety_limits: move pose")
        arm.safe = lambda p: True
        plan = ex.offer_move(pose(0.05, 0.0, 0.3), "calibration pose 3 of 3")
        assert ex.approve(plan.id, "ingrid").accepted and ex.wait_idle(5.0) and ex.state == "done"
        assert [m[0] for m in arm.moves] == ["move_j"]
        world = cfg.robot.T_world_base() @ kinematics.pose_to_matrix(arm.state().tcp_pose)
        np.testing.assert_allclose(world[:3, 3], [0.05, 0.0, 0.3], atol=1e-4)


def test_the_sim_holds_the_board_where_the_config_says():
    from sim import scene

    cfg = CellConfig()
    board = cal.Board.from_config(cfg.calibration)
    np.testing.assert_allclose(
        scene.T_tool_plate(cfg) @ scene.T_plate_board(cfg), cal.T_tool_board_nominal(cfg.calibration, board)
    )


# ---- eye-in-hand: the camera on the wrist, the board on the bin floor ----------------------------
def test_eye_in_hand_poses_look_down_at_the_floor_centre_from_the_cone():
    cfg = CalibrationConfig(mode="eye-in-hand", poses=15, cone_deg=30, roll_deg=45, distance_m=0.33)
    floor = cal._mat(Rotation.from_euler("z", 20, degrees=True).as_matrix(), [0.1, 0.5, -0.02])
    mount = cal._mat(Rotation.from_euler("z", 90, degrees=True).as_matrix(), [0.08, 0.0, -0.08])
    poses = cal.generate_poses_eye_in_hand(cfg, floor, mount, lambda t: True)
    assert len(poses) == 15
    assert cal.median_rotation_between_deg(poses) >= 25
    rolls = []
    for tool in poses:
        cam = tool @ mount
        sight = cam[:3, 2]
        assert cam[:3, 3] + 0.33 * sight == pytest.approx(floor[:3, 3], abs=1e-9)  # the centre, 0.33 m away
        assert math.degrees(math.acos(-sight @ floor[:3, 2])) <= 30 + 1e-6  # within the cone of vertical
        # The image's x seen from above: turned from the floor's x by about the roll.
        x = cam[:3, 0] - (cam[:3, 0] @ floor[:3, 2]) * floor[:3, 2]
        rolls.append(math.degrees(math.atan2(np.cross(floor[:3, 0], x) @ floor[:3, 2], floor[:3, 0] @ x)))
    assert max(abs(r) for r in rolls) <= 45 + 3 and max(rolls) - min(rolls) > 60  # +-roll_deg, spread
    some = cal.generate_poses_eye_in_hand(cfg, floor, mount, lambda t: t[0, 3] > 0.1)  # part unreachable
    assert len(some) == 15 and all(t[0, 3] > 0.1 for t in some)


def test_the_sim_wrist_camera_rides_on_the_tool():
    from robot import kinematics
    from sim import scene
    from sim.cell import SimCell

    fixed = SimCell(CellConfig(), heap=[], time_scale=0.0)
    cfg = CellConfig()
    cfg.calibration.mode = "eye-in-hand"
    wrist = SimCell(cfg, heap=[], time_scale=0.0)
    try:
        above = fixed.T_world_camera()
        q = np.array(cfg.robot.home_q) + [2.7, -0.2, 0.3, -0.1, 0.1, 0.5]
        for cell in (fixed, wrist):
            cell.show_arm_at(q)
        np.testing.assert_allclose(fixed.T_world_camera(), above)  # eye-to-hand: the camera stays put
        mount = scene.T_tool_wrist_camera(cfg)
        assert wrist.T_tool_camera is not None and fixed.T_tool_camera is None
        np.testing.assert_allclose(wrist.T_tool_camera, mount)
        tcp = cfg.robot.T_world_base() @ kinematics.forward(
            q, kinematics.tool_matrix(cfg.robot.tool_offset_m)
        )
        np.testing.assert_allclose(wrist.T_world_camera(), tcp @ mount, atol=1e-12)
        # 8 cm beside the tool's axis, 8 cm behind the TCP (4 cm in front of the flange), looking along z.
        np.testing.assert_allclose(mount[:3, 3], [0.08, 0.0, -0.08], atol=1e-12)
        np.testing.assert_allclose(mount[:3, 2], [0.0, 0.0, 1.0])
        assert wrist.render(noise=False).T_world_camera == pytest.approx(tcp @ mount)  # no pose in the file
        cfg.camera.T_tool_camera = cal._mat(np.eye(3), [0.0, 0.0, 0.05]).tolist()  # a believed mount
        assert wrist.render(noise=False).T_world_camera == pytest.approx(
            tcp @ cal._mat(np.eye(3), [0, 0, 0.05])
        )
    finally:
        fixed.close()
        wrist.close()


@pytest.mark.slow
def test_eye_in_hand_in_the_simulated_cell_recovers_the_wrist_camera(tmp_path, capsys):
    from sim import scene

    cell_file = tmp_path / "cell.toml"
    cell_file.write_text('# my wrist camera\n[calibration]\nmode = "eye-in-hand"\n')
    assert main(["calibrate", "--config", str(cell_file), "--json", "--write"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["error_vs_truth_mm"] < 2.0 and result["error_vs_truth_deg"] < 0.3, result
    assert result["poses_used"] >= 12 and result["residual_mm"] < 1.0 and result["poses_refused"] == []
    assert result["T_base_camera"] is None and "T_base_board" in result
    cfg = load_config(cell_file)
    assert "# my wrist camera" in cell_file.read_text() and cfg.camera.T_base_camera == []
    np.testing.assert_allclose(cfg.camera.T_tool_camera, result["T_tool_camera"], atol=1e-6)
    mm, deg = cal.pose_error(np.array(cfg.camera.T_tool_camera), scene.T_tool_wrist_camera(cfg))
    assert mm < 2.0 and deg < 0.3
    # The board found on the way lies on the bin floor's centre (the world's origin), face up.
    t_wb = cfg.robot.T_world_base() @ np.array(result["T_base_board"])
    board = cal.Board.from_config(cfg.calibration)
    assert (t_wb @ np.append(board.centre, 1.0))[:3] == pytest.approx([0.0, 0.0, 0.004], abs=0.002)
    assert t_wb[2, 2] == pytest.approx(-1.0, abs=1e-3)  # the board's z (into it) points down


# ---- taught poses ----------------------------------------------------------------------------------
def _write_json(path, data) -> str:
    path.write_text(json.dumps(data))
    return str(path)


def test_taught_poses_load_in_both_forms(tmp_path):
    from robot import kinematics

    tool = kinematics.tool_matrix(0.12)
    qs = [
        [1.5, -1.6, 1.5, -1.4, -1.6, 0.2],
        [4.3, -1.4, 1.7, -1.8, -1.5, 2.0],
        [0.0, -1.0, 1.0, 0.0, 1.0, 0.0],
    ]
    tcp = [kinematics.matrix_to_pose(kinematics.forward(q, tool)).tolist() for q in qs]
    poses = cal.load_taught_poses(_write_json(tmp_path / "p.json", [tcp[0], {"q": qs[1]}, tcp[2]]), 0.12)
    assert len(poses) == 3
    for got, q in zip(poses, qs, strict=True):
        np.testing.assert_allclose(got, kinematics.forward(q, tool), atol=1e-12)
    shorter = cal.load_taught_poses(_write_json(tmp_path / "q.json", [{"q": q} for q in qs]), 0.05)
    np.testing.assert_allclose(shorter[0], kinematics.forward(qs[0], kinematics.tool_matrix(0.05)))


GOOD = [0.1, 0.5, 0.3, 3.1, 0.0, 0.0]


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"poses": [GOOD] * 3}, r"expected a JSON list of poses, each \[x, y, z, rx, ry, rz\] or .*got dict"),
        ([GOOD] * 2, "2 poses; calibration takes 3 .* to 100"),
        ([GOOD] * 101, "101 poses; calibration takes 3 .* to 100"),
        ([GOOD, GOOD, GOOD[:5]], r"pose 3: expected \[x, y, z, rx, ry, rz\] .*got 5 values"),
        ([GOOD, "0 0 0 0 0 0", GOOD], r"pose 2: expected \[x, y, z, rx, ry, rz\] .*got str"),
        ([GOOD, [0.1, 0.5, "a", 0, 0, 0], GOOD], r"pose 2: value 3 is not a number \(\"a\"\)"),
        ([GOOD, [0.1, 0.5, True, 0, 0, 0], GOOD], r"pose 2: value 3 is not a number \(true\)"),
        ([GOOD, GOOD, [0.1, float("nan"), 0.3, 0, 0, 0]], r"pose 3: value 2 is not finite \(nan\)"),
        ([GOOD, GOOD, [0.1, 0.5, 0.3, 0, 10**400, 0]], "pose 3: value 5 is not finite"),
        ([[100.0, 500.0, 300.0, 3.1, 0, 0], GOOD, GOOD], "pose 1: y = 500 is beyond 3 m .metres, not millim"),
        (
            [GOOD, [0.1, 0.5, 0.3, 180.0, 0, 0], GOOD],
            "pose 2: the rotation vector's angle 180 is beyond 2 pi",
        ),
        ([GOOD, {"q": [0, 0, 0, 0, 0]}, GOOD], r'pose 2: "q": expected 6 joint angles \(radians\), got 5'),
        (
            [GOOD, {"q": [0, -90, 90, 0, 0, 0]}, GOOD],
            r"pose 2: joint 2 = -90 is beyond \+-2 pi .radians, not",
        ),
        ([GOOD, {"joints": [0] * 6}, GOOD], r"pose 2: expected \{\"q\": \[6 joints\]\}, got the keys"),
        ([GOOD, {"q": [0] * 6, "speed": 1}, GOOD], r"pose 2: expected \{\"q\": \[6 joints\]\}, got the keys"),
    ],
)
def test_bad_taught_poses_are_refused_in_one_line(tmp_path, data, message):
    path = _write_json(tmp_path / "taught.json", data)
    with pytest.raises(cal.UserError, match=message) as e:
        cal.load_taught_poses(path, 0.12)
    assert "\n" not in str(e.value) and str(e.value).startswith(str(path))


def test_a_bad_poses_file_is_one_error_line_before_anything_moves(tmp_path, capsys):
    (tmp_path / "broken.json").write_text("[[0.1, 0.5, 0.3, 3.1, 0, 0],")
    (tmp_path / "huge.json").write_text("[[" + "9" * 5000 + "]]")
    for args, start in (
        (["--poses", str(tmp_path / "broken.json")], f"error: {tmp_path / 'broken.json'}: not valid JSON"),
        (["--poses", str(tmp_path / "huge.json")], f"error: {tmp_path / 'huge.json'}: not valid JSON"),
        (["--poses", str(tmp_path / "none.json")], f"error: poses file not found: {tmp_path / 'none.json'}"),
        (["board", "--out", "b.png", "--poses", "x.json"], "error: --poses belongs to `calibrate` itself"),
        (["world", "--touch", "0", "--poses", "x.json"], "error: --poses belongs to `calibrate` itself"),
    ):
        assert main(["calibrate", "--json", *args]) == 2
        err = capsys.readouterr().err
        assert err.startswith(start) and err.count("\n") == 1, err


@pytest.mark.slow
def test_calibration_visits_taught_poses(tmp_path, capsys):
    """The generated poses written as a person would teach them, half as TCP poses and half as joints,
    visited through the executor: the same camera pose comes out."""
    from robot import kinematics
    from robot.kinematic_arm import KinematicArm
    from sim.cell import SimCell

    cfg = CellConfig()
    cell = SimCell(cfg, heap=[], time_scale=0.0)
    truth = np.linalg.inv(cfg.robot.T_world_base()) @ cell.T_world_camera()
    cell.close()
    arm = KinematicArm(cfg.robot.home_q, cfg.robot.tool_offset_m)
    poses = cal.plan_poses(cfg, arm, truth)
    flange = np.linalg.inv(kinematics.tool_matrix(cfg.robot.tool_offset_m))
    taught = [
        kinematics.matrix_to_pose(t).tolist()
        if i % 2 == 0
        else {"q": kinematics.inverse(t @ flange, cfg.robot.home_q).tolist()}
        for i, t in enumerate(poses)
    ]
    taught.insert(3, [0.0, 0.5, 0.02, math.pi, 0.0, 0.0])  # below the bin's walls: refused, skipped
    path = _write_json(tmp_path / "taught.json", taught)
    assert main(["calibrate", "--json", "--poses", path]) == 0
    result = json.loads(capsys.readouterr().out)
    assert [p["pose"] for p in result["poses_refused"]] == [4]
    assert result["poses_refused"][0]["reason"].startswith("walls: the target puts the TCP at z = 0.020")
    assert result["poses_used"] + result["poses_dropped"] + result["poses_without_board"] == len(poses)
    assert result["error_vs_truth_mm"] < 2.0 and result["error_vs_truth_deg"] < 0.3, result
    assert result["median_rotation_between_poses_deg"] >= 25
