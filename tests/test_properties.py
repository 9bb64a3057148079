"""Property tests (hypothesis): the planner's two checks, and the frame loader, over generated inputs.

- Planning (`plan_pick`, the first check) and the check just before motion (`check_plan`, the second) must
  agree: every plan that the planner makes is accepted by `check_plan` on a healthy arm standing where the
  plan starts, keeps its contact point and tilt inside the limits, and its joints reach its poses; every
  point outside the workspace is refused by name; a stopped or moved arm makes `check_plan` refuse.
- The frame loader either returns a frame that satisfies the frame format or raises `FrameError` (one clear
  line): nothing else, for any camera.json and any bytes in it; a saved frame loads back unchanged.

Runs are derandomised (tests/conftest.py registers the profile), so CI sees the same examples every time.
"""

from __future__ import annotations

import json
import math

import numpy as np
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from core.config import CellConfig
from core.errors import FrameError
from core.frame import Frame, Intrinsics, load_frame, save_frame
from pipeline.ranking import single_point_ranking
from robot import kinematics
from robot.kinematic_arm import KinematicArm
from robot.planning import PickPlan, Refusal, check_plan, plan_pick, tilt_deg

CFG = CellConfig()
LO, HI = np.array(CFG.workspace.min), np.array(CFG.workspace.max)

coordinate = st.floats(-0.4, 0.4, allow_nan=False)
height = st.floats(-0.05, 0.4, allow_nan=False)
# Normals anywhere on the upper hemisphere and a little below the horizon.
polar = st.floats(0.0, 100.0, allow_nan=False)
azimuth = st.floats(-180.0, 180.0, allow_nan=False)


def _normal(polar_deg: float, azimuth_deg: float) -> tuple[float, float, float]:
    t, a = math.radians(polar_deg), math.radians(azimuth_deg)
    return (math.sin(t) * math.cos(a), math.sin(t) * math.sin(a), math.cos(t))


def _plan(point: tuple[float, float, float], normal: tuple[float, float, float]) -> PickPlan | Refusal:
    q0 = np.array(CFG.robot.home_q)
    return plan_pick(single_point_ranking(point, normal), 1, 3, CFG, q0, lambda: 100.0)


@settings(max_examples=60, suppress_health_check=[HealthCheck.too_slow])
@given(coordinate, coordinate, height, polar, azimuth)
def test_every_plan_passes_the_check_before_motion(x, y, z, polar_deg, azimuth_deg) -> None:
    point, normal = (x, y, z), _normal(polar_deg, azimuth_deg)
    outcome = _plan(point, normal)
    inside = bool(np.all(np.array(point) >= LO) and np.all(np.array(point) <= HI))
    if not inside:
        assert isinstance(outcome, Refusal) and any(
            r.startswith("outside_workspace") for r in outcome.reasons
        )
        return
    if isinstance(outcome, Refusal):
        assert outcome.reasons and all(": " in r for r in outcome.reasons)  # a code and readable words
        if polar_deg - CFG.robot.max_tilt_deg > CFG.robot.max_misalignment_deg + 1e-6:
            assert any(r.startswith("tilt_limit") for r in outcome.reasons)
        return
    assert polar_deg <= CFG.robot.max_tilt_deg + CFG.robot.max_misalignment_deg + 1e-6
    base = np.array(CFG.robot.base_in_world)
    tool = kinematics.tool_matrix(CFG.robot.tool_offset_m)
    contact = outcome.waypoint("contact")
    np.testing.assert_allclose(contact.pose[:3] + base, point, atol=1e-9)
    assert tilt_deg(contact.pose) <= CFG.robot.max_tilt_deg + 0.05
    for w in outcome.waypoints:
        reached = kinematics.matrix_to_pose(kinematics.forward(w.q, tool))
        np.testing.assert_allclose(reached[:3], w.pose[:3], atol=1e-6)
        assert np.all(np.abs(w.q) <= kinematics.JOINT_LIMIT) and abs(w.q[2]) <= math.pi + 1e-9
        assert w.speed > 0 and w.duration_s >= 0
    arm = KinematicArm(CFG.robot.home_q, CFG.robot.tool_offset_m)
    arm.connect()
    assert check_plan(outcome, arm, CFG) == []
    arm.protective_stop = True
    assert any(r.startswith("protective_stop") for r in check_plan(outcome, arm, CFG))
    arm.protective_stop = False
    arm.q = arm.q + np.array([0.05, 0, 0, 0, 0, 0])
    assert any(r.startswith("moved") for r in check_plan(outcome, arm, CFG))


@settings(max_examples=25)
@given(coordinate, coordinate, height, polar, azimuth)
def test_a_plan_leaving_the_workspace_is_refused_before_motion(x, y, z, polar_deg, azimuth_deg) -> None:
    """The second check does not trust the first: a plan whose workspace changed is refused."""
    outcome = _plan((x, y, z), _normal(polar_deg, azimuth_deg))
    assume(isinstance(outcome, PickPlan))
    assert isinstance(outcome, PickPlan)
    shrunk = CellConfig()
    shrunk.workspace.max = (x - 0.01, HI[1], HI[2]) if x - 0.01 > LO[0] else (HI[0], HI[1], HI[2])
    shrunk.workspace.min = (LO[0], LO[1], LO[2]) if x - 0.01 > LO[0] else (x + 0.01, LO[1], LO[2])
    arm = KinematicArm(CFG.robot.home_q, CFG.robot.tool_offset_m)
    arm.connect()
    assert any(r.startswith("outside_workspace") for r in check_plan(outcome, arm, shrunk))


# ---- the frame loader ---------------------------------------------------------------------------------

json_scalar = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**6), 10**6),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=5),
)
json_value = st.recursive(
    json_scalar,
    lambda c: st.lists(c, max_size=5) | st.dictionaries(st.text(max_size=3), c, max_size=3),
    max_leaves=20,
)
camera_field = st.one_of(json_value, st.floats(1.0, 100.0), st.integers(1, 40))


@st.composite
def camera_documents(draw: st.DrawFn) -> object:
    """camera.json documents: mostly well-formed dictionaries with some fields broken, or any JSON value."""
    if draw(st.integers(0, 9)) == 0:
        return draw(json_value)
    doc: dict[str, object] = {"width": 8, "height": 6, "fx": 50.0, "fy": 50.0, "cx": 3.5, "cy": 2.5}
    for key in draw(st.lists(st.sampled_from(sorted(doc)), max_size=3, unique=True)):
        if draw(st.booleans()):
            del doc[key]
        else:
            doc[key] = draw(camera_field)
    if draw(st.booleans()):
        doc["T_world_camera"] = draw(
            st.one_of(
                json_value,
                st.lists(
                    st.lists(st.floats(-2, 2, allow_nan=False), min_size=4, max_size=4),
                    min_size=4,
                    max_size=4,
                ),
                st.just(np.eye(4).tolist()),
                st.just(np.zeros((4, 4)).tolist()),
            )
        )
    return doc


def _frame(w: int = 8, h: int = 6, seed: int = 0) -> Frame:
    rng = np.random.default_rng(seed)
    depth = rng.integers(1, 3000, (h, w)).astype(np.float32) / 1000.0
    color = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    return Frame(color, depth, Intrinsics(w, h, 50.0, 50.0, 3.5, 2.5))


def _check_loaded(frame: Frame) -> None:
    h, w = frame.shape
    k = frame.intrinsics
    assert frame.color.shape == (h, w, 3) and (k.width, k.height) == (w, h)
    assert all(math.isfinite(v) for v in (k.fx, k.fy, k.cx, k.cy)) and k.fx > 0 and k.fy > 0
    if frame.T_world_camera is not None:
        r = frame.T_world_camera[:3, :3]
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-3)
        assert np.linalg.det(r) > 0 and np.allclose(frame.T_world_camera[3], [0, 0, 0, 1], atol=1e-6)


@settings(max_examples=150, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(camera_documents())
def test_the_loader_accepts_a_valid_frame_or_names_the_problem(tmp_path, doc) -> None:
    d = save_frame(_frame(), tmp_path / "f")
    (d / "camera.json").write_text(json.dumps(doc))
    try:
        frame = load_frame(d)
    except FrameError as e:
        line = str(e)
        assert line and "\n" not in line and str(d) in line
        return
    _check_loaded(frame)


@settings(max_examples=60, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.binary(max_size=64), st.sampled_from(["camera.json", "objects.json", "color.png", "depth.png"]))
def test_any_bytes_in_a_frame_file_give_a_frame_error(tmp_path, data, name) -> None:
    d = save_frame(_frame(), tmp_path / "f")
    (d / name).write_bytes(data)
    try:
        _check_loaded(load_frame(d))
    except FrameError as e:
        assert "\n" not in str(e) and name in str(e)


@settings(max_examples=30, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.integers(1, 24), st.integers(1, 24), st.integers(0, 2**16))
def test_a_saved_frame_loads_back_unchanged(tmp_path, w, h, seed) -> None:
    frame = _frame(w, h, seed)
    frame.T_world_camera = np.eye(4)
    frame.T_world_camera[:3, 3] = [0.1, -0.2, 0.5]
    back = load_frame(save_frame(frame, tmp_path / "f"))
    np.testing.assert_array_equal(back.color, frame.color)
    np.testing.assert_array_equal(np.round(back.depth * 1000), np.round(frame.depth * 1000))
    assert back.intrinsics == frame.intrinsics
    np.testing.assert_array_equal(back.T_world_camera, frame.T_world_camera)
