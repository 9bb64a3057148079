"""The pick executor on the fake-ur emulator, through the real ur_rtde client and the Robotiq socket.

Each test starts its own emulator subprocess on a distinct 127.0.0.N (`robot/fake_ur/process.py`).
"""

from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np
import pytest

from core.config import CellConfig
from pipeline.ranking import single_point_ranking
from robot.devices import make_arm, make_gripper
from robot.executor import Executor
from robot.fake_ur.process import start_fake_ur
from robot.kinematic_arm import InstantGripper, KinematicArm
from robot.planning import PickPlan, Refusal
from robot.robotiq import RobotiqAirPick
from robot.ur5e import UR5eArm

pytestmark = pytest.mark.slow

POINT = (0.05, 0.02, 0.06)
"""The part's top surface in the world frame; the emulator's object sits there (base frame)."""


def _cfg(host: str) -> CellConfig:
    cfg = CellConfig()
    cfg.robot = dataclasses.replace(cfg.robot, backend="ur5e", host=host)
    cfg.gripper = dataclasses.replace(cfg.gripper, backend="robotiq", host=host)
    return cfg


def _object_in_base(cfg: CellConfig, point=POINT) -> tuple[float, float, float, float]:
    b = np.array(point) - np.array(cfg.robot.base_in_world)
    return (float(b[0]), float(b[1]), float(b[2]), 0.03)


def _wait_for(pred, timeout: float, what: str) -> float:
    """Poll `pred` until true; return the seconds it took (fails the test on timeout)."""
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout:
            pytest.fail(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.005)
    return time.monotonic() - t0


def _history(ex: Executor, ur) -> tuple:
    """What to print when a pick did not end as expected: the last events and what the emulator saw."""
    return [(e.state, e.reason) for e in ex.events()][-4:], ur.query("moves")[-2:], ur.query("events")[-6:]


class _Probe:
    """Calls the application's read paths from another thread and records the slowest answer.

    The bounds the tests put on it (0.5 s) leave room for a loaded 2-core CI machine; a frozen
    application (a ur_rtde constructor holding the GIL) would stall it for the whole fault."""

    def __init__(self, ex: Executor) -> None:
        self.ex = ex
        self.worst = 0.0
        self.calls = 0
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            t0 = time.monotonic()
            _ = self.ex.state, self.ex.arm.state(), self.ex.events(since=10**9)
            self.worst = max(self.worst, time.monotonic() - t0)
            self.calls += 1
            time.sleep(0.01)

    def __enter__(self) -> _Probe:
        self._t.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._t.join()


@pytest.fixture
def cell():
    """An emulator at 10x speed holding one part at POINT, and a running executor on it."""
    cfg0 = CellConfig()
    with start_fake_ur(speed=10.0, objects=[_object_in_base(cfg0)]) as ur:
        cfg = _cfg(ur.host)
        arm, gripper = make_arm(cfg), make_gripper(cfg)
        assert isinstance(arm, UR5eArm) and isinstance(gripper, RobotiqAirPick)
        arm.connect()
        gripper.connect()
        ex = Executor(arm, gripper, cfg)
        ex.start()
        try:
            yield ur, ex
        finally:
            ex.close()
            gripper.disconnect()
            arm.disconnect()


def _offer(ex: Executor, frame_id: int = 1, point=POINT) -> PickPlan:
    plan = ex.offer(single_point_ranking(point, (0, 0, 1)), 1, frame_id)
    assert isinstance(plan, PickPlan), plan
    return plan


def _run_pick(ex: Executor, plan: PickPlan) -> str:
    """Approve `plan`, wait until the executor is idle again, and return the state it ended in."""
    assert ex.approve(plan.id, "alice").accepted
    assert ex.wait_idle(30.0)
    return ex.state


def test_whole_pick_cycle_through_ur_rtde(cell):
    import rtde_receive

    ur, ex = cell
    plan = _offer(ex)
    assert ex.state == "planned" and ex.status().offered is plan
    assert _run_pick(ex, plan) == "done", _history(ex, ur)

    evs = ex.events()
    states = [e.state for e in evs]
    order = ["planned", "approved", "moving", "gripping", "lifting", "transferring", "releasing", "done"]
    assert [s for s in dict.fromkeys(states)] == order
    reasons = [e.reason for e in evs]
    steps = ("above", "approach", "contact", "grip confirmed", "lift", "transfer", "place")
    for step in (*steps, "release confirmed", "retreat"):
        assert step in reasons
    assert reasons.index("grip confirmed") < reasons.index("lift") < reasons.index("release confirmed")
    assert evs[-1].outcome.success and evs[-1].plan_id == plan.id

    moves = ur.query("moves")
    assert [m["type"] for m in moves] == ["moveJ", "moveL", "moveL", "moveL", "moveJ", "moveL", "moveL"]
    assert all(m["result"] == "done" and m["asynchronous"] for m in moves)
    # Speeds the controller saw are the capped ones.
    assert moves[2]["speed"] == pytest.approx(ex.cfg.robot.approach_speed)
    assert max(m["speed"] for m in moves if m["type"] == "moveL") <= ex.cfg.robot.max_linear_speed
    assert max(m["speed"] for m in moves if m["type"] == "moveJ") <= ex.cfg.robot.max_joint_speed

    # The part went to the box's place location with the cup.
    objects = ur.query("objects")
    place = np.array(ex.cfg.vocabulary.categories[0].place) - np.array(ex.cfg.robot.base_in_world)
    assert np.linalg.norm(np.array(objects[0]["position"])[:2] - place[:2]) < 0.005

    r = rtde_receive.RTDEReceiveInterface(ur.host)
    try:
        tcp = np.array(r.getActualTCPPose())
    finally:
        r.disconnect()
    assert np.linalg.norm(tcp[:3] - plan.waypoints[-1].pose[:3]) < 0.001


def test_emulator_killed_mid_move_faults_within_2s_and_reconnects(cell):
    ur, ex = cell
    ur.control("speed 1")
    plan = _offer(ex)
    assert ex.approve(plan.id, "alice").accepted
    _wait_for(lambda: ex.state == "moving", 10, "the approach to start")
    time.sleep(0.3)
    with _Probe(ex) as probe:
        ur.kill()
        took = _wait_for(lambda: ex.state == "fault", 2.0, "a fault after the controller died")
        time.sleep(1.0)  # the application keeps answering while the supervisor retries
    assert took < 2.0
    assert probe.calls > 20 and probe.worst < 0.5, (probe.calls, probe.worst)
    assert not ex.events()[-1].outcome.success
    assert ex.arm.state().link != "up"
    refused = ex.acknowledge("alice")
    assert not refused.accepted and "link" in refused.reason

    ur.restart()
    ur.control("speed 10")
    ur.control("object {} {} {} {}".format(*_object_in_base(ex.cfg)))
    _wait_for(lambda: ex.arm.state().link == "up", 15, "the link to come back")
    assert ex.acknowledge("alice").accepted and ex.state == "idle"
    plan2 = _offer(ex, frame_id=2)
    assert _run_pick(ex, plan2) == "done", _history(ex, ur)


def test_hung_controller_does_not_freeze_the_application(cell):
    ur, ex = cell
    with _Probe(ex) as probe:
        ur.control("hang")
        _wait_for(lambda: ex.state == "fault", 3.0, "a fault after the controller hung")
        refusal = ex.offer(single_point_ranking(POINT, (0, 0, 1)), 1, 5)
        time.sleep(1.0)
    assert isinstance(refusal, Refusal)
    # The controller stopped answering but kept its sockets open: the frozen getTimestamp() gave it away.
    assert any("timestamp stopped advancing" in why for _, why in ex.arm.link_log), ex.arm.link_log
    assert probe.calls > 50 and probe.worst < 0.5, (probe.calls, probe.worst)
    # A fresh connection to the hung controller is refused by the probe, with a reason, without freezing.
    ticks: list[float] = []
    stop = threading.Event()

    def tick() -> None:
        while not stop.is_set():
            ticks.append(time.monotonic())
            time.sleep(0.01)

    t = threading.Thread(target=tick)
    t.start()
    try:
        fresh = UR5eArm(ur.host, connect_timeout_s=3.0)
        with pytest.raises(Exception, match="did not answer|handshake|not answered"):
            fresh.connect()
    finally:
        stop.set()
        t.join()
    assert max(np.diff(ticks)) < 0.5


def test_protective_stop_faults_until_a_person_unlocks(cell):
    from dashboard_client import DashboardClient

    ur, ex = cell
    ur.control("speed 1")
    plan = _offer(ex)
    assert ex.approve(plan.id, "alice").accepted
    _wait_for(lambda: ur.query("moves"), 10, "the approach to start")
    ur.control("protective-stop")
    stopped_at = time.monotonic()
    _wait_for(lambda: ex.state == "fault", 2.0, "a fault after the protective stop")
    assert ex.events()[-1].reason == "protective_stop"
    assert ex.arm.state().protective_stop
    time.sleep(1.0)
    d = ex.acknowledge("alice")
    assert not d.accepted and "protective stop" in d.reason
    assert ex.state == "fault"
    assert not any("unlocked" in e[1] for e in ur.query("events"))  # nobody but the person unlocks

    # The person: inspects, then unlocks through the dashboard server (refused in the first 5 s).
    dash = DashboardClient(ur.host)
    dash.connect(2000)
    try:
        with pytest.raises(RuntimeError, match="5s after occurrence"):
            dash.unlockProtectiveStop()
        time.sleep(max(0.0, stopped_at + 5.2 - time.monotonic()))
        dash.unlockProtectiveStop()
    finally:
        dash.disconnect()
    _wait_for(lambda: ex.acknowledge("alice").accepted, 10, "the acknowledgement after the unlock")
    assert ex.state == "idle"
    ur.control("speed 10")
    plan2 = _offer(ex, frame_id=2)
    assert _run_pick(ex, plan2) == "done", _history(ex, ur)


def test_part_lost_during_transfer_is_a_failed_pick(cell):
    ur, ex = cell
    ur.control("speed 2")
    plan = _offer(ex)
    assert ex.approve(plan.id, "alice").accepted
    _wait_for(lambda: ex.state == "transferring", 20, "the transfer")
    assert ur.control("lose-part") == "ok part lost"
    assert ex.wait_idle(5.0)
    assert ex.state == "failed"
    last = ex.events()[-1]
    assert last.reason.startswith("part_lost:") and last.outcome.kind == "grasp"
    moves = ur.query("moves")
    assert [m["type"] for m in moves] == ["moveJ", "moveL", "moveL", "moveL", "moveJ"]  # no descent
    assert moves[-1]["result"] != "done"


def test_grip_not_confirmed_backs_off_and_fails(cell):
    ur, ex = cell
    ur.control("clear-objects")
    plan = _offer(ex)
    assert _run_pick(ex, plan) == "failed"
    assert ex.events()[-1].reason.startswith("grip_not_confirmed:")
    moves = ur.query("moves")
    assert [m["type"] for m in moves] == ["moveJ", "moveL", "moveL", "moveL"]
    np.testing.assert_allclose(moves[-1]["target"], plan.waypoint("approach").pose, atol=1e-9)


def test_deadline_stops_the_arm_and_faults():
    cfg = CellConfig()
    arm = KinematicArm(cfg.robot.home_q, cfg.robot.tool_offset_m, speedup=0.05)  # 20 times too slow
    arm.connect()
    ex = Executor(arm, InstantGripper(), cfg)
    arm.q = _offer(ex).waypoint("above").q + [0.1, 0, 0, 0, 0, 0]  # start 0.1 rad from the first target
    with ex:
        plan = _offer(ex, frame_id=2)
        assert plan.waypoints[0].duration_s < 0.6
        assert ex.approve(plan.id, "bob").accepted
        assert ex.wait_idle(1.5 * plan.waypoints[0].duration_s + 3)
    assert ex.state == "fault"
    assert ex.events()[-1].reason.startswith("deadline: the above move took over")
    assert arm.motion_status() == "done" and len(arm.moves) == 1  # stopped where it was


def test_stop_interrupts_motion_at_once(cell):
    ur, ex = cell
    ur.control("speed 1")
    plan = _offer(ex)
    assert ex.approve(plan.id, "alice").accepted
    _wait_for(lambda: ex.state == "moving", 10, "the approach to start")
    time.sleep(0.3)
    ex.stop("alice")
    took = _wait_for(lambda: ex.state == "stopped", 1.0, "the stop")
    assert took < 0.75
    moves = ur.query("moves")
    assert len(moves) == 1 and moves[0]["result"] == "stopped"
    assert not ex.approve(plan.id, "alice").accepted
    assert ex.acknowledge("alice").accepted and ex.state == "idle"


def test_emergency_stop_is_a_fault_until_released(cell):
    ur, ex = cell
    ur.control("estop")
    _wait_for(lambda: ex.state == "fault", 2.0, "a fault after the emergency stop")
    assert ex.events()[-1].reason == "emergency_stop" and ex.events()[-1].who == "arm"
    d = ex.acknowledge("alice")
    assert not d.accepted and "emergency stop" in d.reason
    assert isinstance(ex.offer(single_point_ranking(POINT, (0, 0, 1)), 1, 2), Refusal)

    ur.control("clear")  # a person released the button (the emulator powers the arm back on)
    _wait_for(lambda: ex.acknowledge("alice").accepted, 5, "the acknowledgement after the release")
    plan = _wait_for_plan(ex, frame_id=4)
    assert _run_pick(ex, plan) == "done", _history(ex, ur)


def _wait_for_plan(ex: Executor, frame_id: int) -> PickPlan:
    """Offer until the controller accepts commands again (its script is re-uploaded after power-on)."""
    end = time.monotonic() + 10
    while True:
        r = ex.offer(single_point_ranking(POINT, (0, 0, 1)), 1, frame_id)
        if isinstance(r, PickPlan) or time.monotonic() > end:
            assert isinstance(r, PickPlan), r
            return r
        time.sleep(0.1)


def _kinematic_executor(clock=time.time) -> tuple[KinematicArm, Executor]:
    cfg = CellConfig()
    arm = KinematicArm(cfg.robot.home_q, cfg.robot.tool_offset_m, speedup=50.0)
    arm.connect()
    return arm, Executor(arm, InstantGripper(), cfg, clock=clock)


def test_approvals_are_single_use_fresh_and_expire():
    now = [1000.0]
    arm, ex = _kinematic_executor(clock=lambda: now[0])
    with ex:
        assert ex.approve("0123456789ab", "mallory").reason.startswith("foreign:")
        old = _offer(ex, frame_id=1)
        new = _offer(ex, frame_id=1)  # replaces the older offer of the same scene
        assert ex.approve(old.id, "alice").reason.startswith("reused:")
        ex.new_frame(2)
        assert ex.state == "idle" and ex.status().offered is None
        assert not ex.approve(new.id, "alice").accepted
        assert isinstance(ex.offer(single_point_ranking(POINT, (0, 0, 1)), 1, 1), Refusal)  # stale frame
        late = _offer(ex, frame_id=2)
        now[0] = late.expires_at + 0.1
        assert ex.approve(late.id, "alice").reason.startswith("expired:")
        rejected = _offer(ex, frame_id=3)
        assert ex.reject(rejected.id, "alice").accepted and ex.state == "idle"
        assert ex.approve(rejected.id, "alice").reason.startswith("reused:")
        good = _offer(ex, frame_id=4)
        assert ex.approve(good.id, "alice").accepted
        assert ex.approve(good.id, "bob").reason.startswith("reused:")
        assert ex.wait_idle(10.0) and ex.state == "done"
    assert len(arm.moves) == len(good.waypoints)  # only the approved plan moved the arm
    assert [e.who for e in ex.events() if e.state == "approved" and e.reason == "approved"] == ["alice"]


def test_the_approved_plan_is_checked_again_before_motion():
    arm, ex = _kinematic_executor()
    plan = _offer(ex)
    arm.safe = lambda pose: False  # the controller's safety limits changed after the offer
    with ex:
        assert ex.approve(plan.id, "alice").accepted
        assert ex.wait_idle(5.0)
    assert ex.state == "failed"
    assert ex.events()[-1].reason.startswith("refused at execution: safety_limits:")
    assert arm.moves == []


def test_a_backend_bug_faults_instead_of_hanging_the_executor():
    arm, ex = _kinematic_executor()
    plan = _offer(ex)

    def broken(pose, speed, acceleration):
        raise ValueError("bad pose")

    arm.move_l = broken  # the first linear move (the approach) hits a bug in the backend
    with ex:
        assert ex.approve(plan.id, "alice").accepted
        assert ex.wait_idle(5.0)
        assert ex.state == "fault"
        assert ex.events()[-1].reason == "internal: ValueError: bad pose"
        assert ex.acknowledge("alice").accepted  # the executor thread is still alive
        assert isinstance(ex.offer(single_point_ranking(POINT, (0, 0, 1)), 1, 2), PickPlan)


def test_clear_view_after_a_failed_grip_returns_along_the_planned_path():
    cfg = CellConfig()
    cfg.gripper.grip_timeout_s = 0.2
    arm = KinematicArm(cfg.robot.home_q, cfg.robot.tool_offset_m, speedup=50.0)
    arm.connect()
    gripper = InstantGripper()
    gripper.holds = False
    for clear in (False, True):
        cfg.executor.clear_view_after_failure = clear
        arm.q, arm.moves = np.array(cfg.robot.home_q, float), []
        with Executor(arm, gripper, cfg) as ex:
            plan = _offer(ex)
            assert ex.approve(plan.id, "alice").accepted and ex.wait_idle(20.0)
            assert ex.events()[-1].reason.startswith("grip_not_confirmed:")
        kinds = [k for k, _ in arm.moves]
        if not clear:  # waits at the approach pose, above the bin
            assert kinds == ["move_j", "move_l", "move_l", "move_l"]
            np.testing.assert_allclose(arm.moves[-1][1], plan.waypoint("approach").pose, atol=1e-9)
        else:  # up the approach line, then the planned joint move reversed: back where the plan started
            assert kinds == ["move_j", "move_l", "move_l", "move_l", "move_l", "move_j"]
            np.testing.assert_allclose(arm.moves[-2][1], plan.waypoint("above").pose, atol=1e-9)
            np.testing.assert_allclose(arm.q, plan.q_start, atol=1e-6)


def test_clear_view_after_a_part_lost_in_the_lift_goes_on_to_above_the_place():
    cfg = CellConfig()
    cfg.executor.clear_view_after_failure = True
    arm = KinematicArm(cfg.robot.home_q, cfg.robot.tool_offset_m, speedup=5.0)
    arm.connect()
    gripper = InstantGripper()
    with Executor(arm, gripper, cfg) as ex:
        plan = _offer(ex)
        assert ex.approve(plan.id, "alice").accepted
        _wait_for(lambda: ex.state == "lifting", 20, "the lift")
        gripper.drop()
        assert ex.wait_idle(20.0)
        assert ex.events()[-1].reason.startswith("part_lost:")
    np.testing.assert_allclose(arm.q, plan.waypoint("transfer").q, atol=1e-6)  # above the tray, not lower


def test_deadlines_run_on_the_motion_clock():
    # A motion clock that races ahead (a simulated arm falling behind the wall) misses the deadline; the
    # same slow arm on a clock that does not advance during the move keeps it.
    cfg = CellConfig()
    for clock_speed, state in ((100.0, "fault"), (0.0, "done")):
        arm = KinematicArm(cfg.robot.home_q, cfg.robot.tool_offset_m, speedup=5.0)
        arm.connect()
        t0 = time.monotonic()
        ex = Executor(
            arm, InstantGripper(), cfg, motion_clock=lambda s=clock_speed, t0=t0: s * (time.monotonic() - t0)
        )
        with ex:
            plan = _offer(ex)
            assert ex.approve(plan.id, "bob").accepted and ex.wait_idle(60.0)
        assert ex.state == state, ex.events()[-1].reason
        if state == "fault":
            assert ex.events()[-1].reason.startswith("deadline:")
