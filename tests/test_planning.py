"""Pick planning: waypoint poses, joint solutions, the tilt limit, speed caps and refusals with reasons."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.config import CellConfig
from pipeline.ranking import single_point_ranking
from robot import kinematics
from robot.kinematic_arm import KinematicArm
from robot.planning import PickPlan, Refusal, check_plan, plan_pick, tilt_deg, trapezoid_duration


@pytest.fixture
def cfg() -> CellConfig:
    return CellConfig()


def _plan(cfg: CellConfig, point, normal, label="box", now=1000.0) -> PickPlan | Refusal:
    return plan_pick(
        single_point_ranking(point, normal, label), 1, 7, cfg, np.array(cfg.robot.home_q), lambda: now
    )


def _tool_axis(pose: np.ndarray) -> np.ndarray:
    return Rotation.from_rotvec(pose[3:6]).as_matrix()[:, 2]


def test_vertical_pick_waypoints(cfg):
    point = np.array([0.05, -0.03, 0.06])
    plan = _plan(cfg, point, (0, 0, 1))
    assert isinstance(plan, PickPlan), plan
    base = np.array(cfg.robot.base_in_world)
    names = [w.name for w in plan.waypoints]
    assert names == ["above", "approach", "contact", "lift", "transfer", "place", "retreat"]
    contact = plan.waypoint("contact")
    np.testing.assert_allclose(contact.pose[:3], point - base, atol=1e-9)
    np.testing.assert_allclose(_tool_axis(contact.pose), [0, 0, -1], atol=1e-9)
    np.testing.assert_allclose(plan.waypoint("approach").pose[:3], point - base + [0, 0, 0.08], atol=1e-9)
    above = plan.waypoint("above").pose[
        :3
    ]  # the joint-space move ends above the approach, at the carry height
    np.testing.assert_allclose(above, [*(point - base)[:2], cfg.robot.carry_height_m - base[2]], atol=1e-9)
    # The lift goes up to the carry height, where the part hanging below the cup clears the bin walls.
    carry = cfg.robot.carry_height_m
    assert carry > point[2] + cfg.robot.lift_m
    lift = plan.waypoint("lift").pose[:3]
    np.testing.assert_allclose(lift, [*(point - base)[:2], carry - base[2]], atol=1e-9)
    place = np.array(cfg.vocabulary.categories[0].place) - base
    transfer = plan.waypoint("transfer").pose[:3]
    np.testing.assert_allclose(transfer, [*place[:2], carry - base[2]], atol=1e-9)
    np.testing.assert_allclose(plan.waypoint("place").pose[:3], place, atol=1e-9)
    np.testing.assert_allclose(plan.waypoint("retreat").pose[:3], place + [0, 0, 0.08], atol=1e-9)
    for name in ("lift", "transfer", "place", "retreat"):
        np.testing.assert_allclose(_tool_axis(plan.waypoint(name).pose), [0, 0, -1], atol=1e-9)
    tool = kinematics.tool_matrix(cfg.robot.tool_offset_m)
    for w in plan.waypoints:  # every joint solution reaches its pose
        np.testing.assert_allclose(
            kinematics.forward(w.q, tool), kinematics.pose_to_matrix(w.pose), atol=1e-6
        )
        assert w.duration_s > 0
    assert plan.tilt_deg == pytest.approx(0.0, abs=1e-6)
    assert plan.expires_at == pytest.approx(1000.0 + cfg.executor.approval_ttl_s)
    assert plan.category == "box" and plan.frame_id == 7 and plan.object_id == 1


def test_speeds_are_capped_by_the_config(cfg):
    cfg.robot = dataclasses.replace(cfg.robot, max_joint_speed=0.5, max_linear_speed=0.1, approach_speed=0.02)
    plan = _plan(cfg, (0.0, 0.0, 0.05), (0, 0, 1))
    assert isinstance(plan, PickPlan)
    speeds = {w.name: w.speed for w in plan.waypoints}
    assert speeds == {
        "above": 0.5,
        "approach": 0.1,
        "contact": 0.02,
        "lift": 0.1,
        "transfer": 0.5,
        "place": 0.1,
        "retreat": 0.1,
    }
    # The slow final approach takes as long as its distance at the capped speed (plus ramps).
    assert plan.waypoint("contact").duration_s == pytest.approx(trapezoid_duration(0.08, 0.02, 0.5))


def test_tilted_normal_tool_against_normal(cfg):
    n = np.array([math.sin(math.radians(20)), 0.0, math.cos(math.radians(20))])
    plan = _plan(cfg, (0.1, 0.0, 0.05), n)
    assert isinstance(plan, PickPlan), plan
    contact = plan.waypoint("contact")
    np.testing.assert_allclose(_tool_axis(contact.pose), -n, atol=1e-9)
    assert plan.tilt_deg == pytest.approx(20.0)
    assert tilt_deg(contact.pose) == pytest.approx(20.0)
    # The approach lies out along the normal, so the final approach runs against it.
    d = plan.waypoint("approach").pose[:3] - contact.pose[:3]
    np.testing.assert_allclose(d, cfg.robot.approach_offset_m * n, atol=1e-9)


def test_the_contact_pose_presses_into_the_part_along_the_tool_axis(cfg):
    n = np.array([math.sin(math.radians(20)), 0.0, math.cos(math.radians(20))])
    cfg.robot.contact_press_m = 0.006
    plan = _plan(cfg, (0.1, 0.0, 0.05), n)
    assert isinstance(plan, PickPlan), plan
    contact = plan.waypoint("contact")
    # Base and world share their axes here: the contact lies 6 mm beyond the point, against the normal.
    point_base = np.array([0.1, 0.0, 0.05]) - np.array(cfg.robot.base_in_world)
    np.testing.assert_allclose(contact.pose[:3] - point_base, -0.006 * n, atol=1e-8)
    np.testing.assert_allclose(plan.point_world, [0.1, 0.0, 0.05])  # the plan's suction point stays
    d = plan.waypoint("approach").pose[:3] - point_base
    np.testing.assert_allclose(d, cfg.robot.approach_offset_m * n, atol=1e-9)


def test_withdraw_backs_out_along_the_normal_before_the_vertical_lift(cfg):
    n = np.array([math.sin(math.radians(25)), 0.0, math.cos(math.radians(25))])
    cfg.robot.withdraw_m = 0.03
    plan = _plan(cfg, (0.1, 0.0, 0.05), n)
    assert isinstance(plan, PickPlan), plan
    names = [w.name for w in plan.waypoints]
    assert names[names.index("contact") + 1 : names.index("contact") + 3] == ["withdraw", "lift"]
    wd, lift, contact = plan.waypoint("withdraw"), plan.waypoint("lift"), plan.waypoint("contact")
    np.testing.assert_allclose(wd.pose[:3] - contact.pose[:3], 0.03 * n, atol=1e-9)
    np.testing.assert_allclose(lift.pose[:2], wd.pose[:2], atol=1e-9)  # then straight up
    assert wd.speed == cfg.robot.approach_speed and lift.pose[2] > wd.pose[2]


def test_withdraw_up_rises_straight_from_the_contact_at_the_approach_speed(cfg):
    n = np.array([math.sin(math.radians(25)), 0.0, math.cos(math.radians(25))])
    cfg.robot.withdraw_m = 0.03
    cfg.robot.withdraw_direction = "up"
    plan = _plan(cfg, (0.1, 0.0, 0.05), n)
    assert isinstance(plan, PickPlan), plan
    wd, lift, contact = plan.waypoint("withdraw"), plan.waypoint("lift"), plan.waypoint("contact")
    np.testing.assert_allclose(wd.pose[:3] - contact.pose[:3], [0.0, 0.0, 0.03], atol=1e-9)
    np.testing.assert_allclose(wd.pose[3:], contact.pose[3:], atol=1e-9)  # the tool keeps its tilt
    np.testing.assert_allclose(lift.pose[:2], wd.pose[:2], atol=1e-9)
    assert wd.speed == cfg.robot.approach_speed and lift.pose[2] > wd.pose[2]


def test_tilt_is_limited_to_max_tilt(cfg):
    n = np.array([math.sin(math.radians(45)), 0.0, math.cos(math.radians(45))])
    plan = _plan(cfg, (0.1, 0.0, 0.05), n)
    assert isinstance(plan, PickPlan), plan
    assert plan.tilt_deg == pytest.approx(cfg.robot.max_tilt_deg)
    assert tilt_deg(plan.waypoint("contact").pose) == pytest.approx(35.0)


@pytest.mark.parametrize(
    ("point", "normal", "label", "code"),
    [
        (
            (0.1, 0.0, 0.05),
            (math.sin(math.radians(55)), 0.0, math.cos(math.radians(55))),
            "box",
            "tilt_limit",
        ),
        ((0.5, 0.0, 0.05), (0, 0, 1), "box", "outside_workspace"),
        ((0.0, 0.0, 0.05), (0, 0, 1), "unknown", "no_place"),
    ],
)
def test_refusals_name_the_reason(cfg, point, normal, label, code):
    cfg.vocabulary.sort_unknown = False
    r = _plan(cfg, point, normal, label)
    assert isinstance(r, Refusal)
    assert any(reason.startswith(code + ":") for reason in r.reasons), r.reasons


def test_unknown_objects_go_to_the_unsorted_tote(cfg):
    plan = _plan(cfg, (0.0, 0.0, 0.05), (0, 0, 1), "unknown")
    assert isinstance(plan, PickPlan), plan
    base = np.array(cfg.robot.base_in_world)
    release = plan.waypoint("place").pose[:3] + base
    np.testing.assert_allclose(release, cfg.vocabulary.unknown_place, atol=1e-9)
    assert plan.category == "unknown"


def test_unreachable_contact_is_no_ik(cfg):
    cfg.robot = dataclasses.replace(cfg.robot, base_in_world=(0.0, -1.5, 0.0))
    r = _plan(cfg, (0.0, 0.15, 0.02), (0, 0, 1))
    assert isinstance(r, Refusal)
    assert r.reasons == ["no_ik: above pose unreachable"]


def test_results_that_cannot_be_planned(cfg):
    res = single_point_ranking((0.0, 0.0, 0.05), (0, 0, 1))
    q = np.array(cfg.robot.home_q)
    assert plan_pick(res, 5, 1, cfg, q, lambda: 0.0).reasons[0].startswith("unknown_object:")
    steep = dataclasses.replace(res.objects[0], best=None, rejected="too_steep")
    res = dataclasses.replace(res, objects=(steep,))
    assert plan_pick(res, 1, 1, cfg, q, lambda: 0.0).reasons == ["no_suction_point: too_steep"]
    res = dataclasses.replace(res, result=dataclasses.replace(res.result, coordinates="camera"))
    assert plan_pick(res, 1, 1, cfg, q, lambda: 0.0).reasons[0].startswith("not_world:")


def test_check_plan_passes_a_good_plan_and_names_each_problem(cfg):
    arm = KinematicArm(cfg.robot.home_q, cfg.robot.tool_offset_m)
    arm.connect()
    plan = _plan(cfg, (0.05, 0.05, 0.05), (0, 0, 1))
    assert isinstance(plan, PickPlan)
    assert check_plan(plan, arm, cfg) == []

    arm.safe = lambda pose: pose[2] > 0.3  # only the higher waypoints are within the "safety limits"
    reasons = check_plan(plan, arm, cfg)
    assert "safety_limits: contact pose is outside the controller's safety limits" in reasons
    arm.safe = lambda pose: True

    arm.protective_stop = True
    assert check_plan(plan, arm, cfg) == [
        "protective_stop: the robot is protectively stopped",
        "safety_mode: 3, not normal (1)",
    ]
    arm.protective_stop, arm.robot_mode = False, 5
    assert check_plan(plan, arm, cfg) == ["robot_mode: 5, not running (7)"]
    arm.robot_mode = 7

    small = dataclasses.replace(cfg, workspace=dataclasses.replace(cfg.workspace, max=(0.29, 0.19, 0.04)))
    assert any(r.startswith("outside_workspace:") for r in check_plan(plan, arm, small))
    strict = dataclasses.replace(cfg, robot=dataclasses.replace(cfg.robot, max_tilt_deg=0.0))
    tilted = _plan(cfg, (0.05, 0.05, 0.05), (0.3, 0.0, 1.0))
    assert any(r.startswith("tilt_limit:") for r in check_plan(tilted, arm, strict))

    arm.q = arm.q + [0.05, 0, 0, 0, 0, 0]  # someone moved the arm since the plan was made
    assert check_plan(plan, arm, cfg) == ["moved: the arm is no longer where the plan starts; plan again"]
    arm.q = arm.q - [0.05, 0, 0, 0, 0, 0]

    far = dataclasses.replace(plan.waypoint("lift"), pose=plan.waypoint("lift").pose + [0, 2.0, 0, 0, 0, 0])
    broken = dataclasses.replace(plan, waypoints=[far if w.name == "lift" else w for w in plan.waypoints])
    assert "no_ik: lift pose unreachable" in check_plan(broken, arm, cfg)


def test_a_low_start_departs_straight_up_first(cfg):
    first = _plan(cfg, (0.05, 0.0, 0.05), (0, 0, 1))
    assert isinstance(first, PickPlan)
    q_in_bin = first.waypoint("contact").q  # e.g. after a failed grip the arm rests in the bin
    plan = plan_pick(single_point_ranking((-0.1, 0.05, 0.05), (0, 0, 1)), 1, 8, cfg, q_in_bin, lambda: 0.0)
    assert isinstance(plan, PickPlan), plan
    assert [w.name for w in plan.waypoints][:2] == ["depart", "above"]
    depart = plan.waypoint("depart")
    start = first.waypoint("contact").pose
    np.testing.assert_allclose(depart.pose[:2], start[:2], atol=1e-9)  # straight up, same orientation
    np.testing.assert_allclose(depart.pose[3:], start[3:], atol=1e-9)
    assert depart.pose[2] + cfg.robot.base_in_world[2] == pytest.approx(cfg.robot.carry_height_m)
    assert depart.motion == "move_l" and depart.speed == cfg.robot.max_linear_speed


def test_a_wrist_wound_near_its_limit_still_reaches_the_next_pick(cfg):
    # The arm after a release at the can tray, its last joint at -4.52 rad: the nearest turn of the next
    # pick's wrist angle (-6.86) lies past the -2 pi limit; the planner takes the nearest one within it.
    q = np.array([0.18818135, -1.94535183, -1.47636872, 1.85092423, -1.57079633, -4.52420763])
    plan = plan_pick(
        single_point_ranking((0.2188, 0.0853, 0.0593), (0, 0, 1), "can"), 1, 1, cfg, q, lambda: 0.0
    )
    assert isinstance(plan, PickPlan), plan
    assert all(np.all(np.abs(w.q) <= kinematics.JOINT_LIMIT) for w in plan.waypoints)


def test_a_rotated_base_gives_the_same_world_poses(cfg):
    """robot.base_in_world as a full pose: the waypoints are the same in the world, expressed in the base."""
    point, normal = np.array([0.08, 0.05, 0.06]), np.array([0.2, -0.1, 1.0])
    aligned = _plan(cfg, point, normal)
    turn = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    t_wb = np.eye(4)
    t_wb[:3, :3], t_wb[:3, 3] = turn, cfg.robot.base_in_world
    rotated_cfg = dataclasses.replace(cfg, robot=dataclasses.replace(cfg.robot, base_in_world=t_wb.tolist()))
    rotated = _plan(rotated_cfg, point, normal)
    assert isinstance(aligned, PickPlan) and isinstance(rotated, PickPlan), (aligned, rotated)
    tool = kinematics.tool_matrix(cfg.robot.tool_offset_m)
    for name in ("above", "approach", "contact", "lift", "transfer", "place", "retreat"):
        a, r = aligned.waypoint(name), rotated.waypoint(name)
        world_a = cfg.robot.T_world_base() @ kinematics.forward(a.q, tool)
        world_r = t_wb @ kinematics.forward(r.q, tool)
        np.testing.assert_allclose(world_r, world_a, atol=1e-6, err_msg=name)
        assert not np.allclose(r.pose[:2], a.pose[:2], atol=1e-3), name  # the base-frame poses do differ
    assert tilt_deg(rotated.waypoint("contact").pose, t_wb) == pytest.approx(aligned.tilt_deg, abs=1e-6)
    arm = KinematicArm(rotated.q_start, cfg.robot.tool_offset_m)
    arm.connect()
    assert check_plan(rotated, arm, rotated_cfg) == []
