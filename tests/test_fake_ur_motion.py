"""The emulator's motion model in-process, stepped by hand: durations, braking, the safety plane, the gripper.

No sockets here: `Controller._tick_motion(dt)` and the gripper's `tick()` are driven with a fixed step so
the numbers are exact; tests/test_fake_ur.py covers the same behaviour through the real ur_rtde client.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot import kinematics as kin
from robot.fake_ur.controller import HOME_Q, Controller, ControllerFault, FakeURConfig
from robot.planning import trapezoid_duration

DT = 0.004


def step(ctl: Controller) -> None:
    """One controller tick of DT (the tick thread holds the lock the same way)."""
    with ctl.lock:
        ctl._motion_clock = None  # stepping by hand: no wall-clock cap on the first tick
        ctl._tick_motion(DT)


def run(ctl: Controller, limit_s: float = 20.0) -> float:
    """Tick until the motion ends; the simulated seconds it took."""
    t = 0.0
    while ctl.motion_active():
        step(ctl)
        t += DT
        assert t < limit_s, "the motion never ended"
    return t


@pytest.mark.parametrize("speed", [1.0, 4.0])
def test_movel_follows_a_trapezoid_scaled_by_k(speed):
    ctl = Controller(FakeURConfig(speed=speed))
    start = ctl.tcp_pose()
    target = start.copy()
    target[:3] += [0.12, -0.05, -0.10]
    rec = ctl.start_move_l("moveL", target, target, 0.25, 1.2, False)
    t = run(ctl)
    expected = trapezoid_duration(float(np.linalg.norm(target[:3] - start[:3])), 0.25 * speed, 1.2 * speed**2)
    assert t == pytest.approx(expected, rel=0.05, abs=2 * DT)
    assert rec.result == "done"
    assert np.linalg.norm(ctl.tcp_pose()[:3] - target[:3]) < 1e-9
    # The tool stays on the line: sample the path halfway.
    ctl2 = Controller(FakeURConfig())
    ctl2.start_move_l("moveL", target, target, 0.25, 1.2, False)
    for _ in range(int(expected / 2 / DT)):
        step(ctl2)
    p = ctl2.tcp_pose()[:3]
    d = target[:3] - start[:3]
    off_line = np.linalg.norm(np.cross(p - start[:3], d)) / np.linalg.norm(d)
    assert off_line < 1e-4


def test_movej_time_is_set_by_the_largest_joint_travel():
    ctl = Controller(FakeURConfig())
    q = HOME_Q + np.array([0.8, -0.2, 0.3, 0.0, 0.1, -0.5])
    ctl.start_move_j("moveJ", q, q, 1.0, 1.4, False)
    assert run(ctl) == pytest.approx(trapezoid_duration(0.8, 1.0, 1.4), rel=0.05, abs=2 * DT)
    assert np.allclose(ctl.q, q)


def test_no_joint_moves_faster_than_180_degrees_per_second():
    ctl = Controller(FakeURConfig())
    q = HOME_Q + np.array([2.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    ctl.start_move_j("moveJ", q, q, 6.0, 40.0, False)  # asks for 6 rad/s
    assert run(ctl) == pytest.approx(trapezoid_duration(2.0, math.pi, 40.0), rel=0.05, abs=2 * DT)


def test_stop_brakes_at_the_given_deceleration():
    ctl = Controller(FakeURConfig())
    start = ctl.tcp_pose()
    target = start.copy()
    target[0] += 0.4
    rec = ctl.start_move_l("moveL", target, target, 0.2, 1.0, True)
    for _ in range(int(1.0 / DT)):  # cruising at 0.2 m/s after 0.2 s
        step(ctl)
    at_stop = ctl.tcp_pose()[0]
    ctl.stop_motion(2.0)
    t = run(ctl)
    assert t == pytest.approx(0.2 / 2.0, abs=2 * DT)
    assert ctl.tcp_pose()[0] - at_stop == pytest.approx(0.2**2 / (2 * 2.0), abs=1e-3)
    assert rec.result == "stopped" and ctl.is_steady()


def test_the_safety_plane_protective_stops_and_blocks_moves():
    ctl = Controller(FakeURConfig(safety_plane_z=0.2))
    ctl.start_program("test")
    target = ctl.tcp_pose()
    target[2] = 0.0
    rec = ctl.start_move_l("moveL", target, target, 0.25, 1.2, False)
    run(ctl)
    assert rec.result == "protective_stop" and ctl.protective_stopped and not ctl.program_running
    assert ctl.tcp_pose()[2] >= 0.2 - 1e-9
    with pytest.raises(ControllerFault):
        ctl.start_move_j("moveJ", HOME_Q, HOME_Q, 1.0, 1.0, False)
    assert ctl.unlock_protective_stop().startswith("Cannot unlock protective stop until 5s")
    assert ctl.start_program("test") is None, "a program started during a protective stop"
    ctl.protective_stop_time = ctl.now() - 5.1
    assert ctl.unlock_protective_stop() == "Protective stop releasing"
    assert ctl.start_program("test") is not None


def test_a_line_without_inverse_kinematics_is_a_runtime_error():
    ctl = Controller(FakeURConfig())
    far = ctl.tcp_pose()
    far[:3] = [1.2, 0.0, 0.3]
    with pytest.raises(ControllerFault, match="inverse kinematics"):
        ctl.start_move_l("moveL", far, far, 0.25, 1.2, False)
    assert ctl.moves == [], "a refused move must not be recorded as executed"


def test_the_cup_holds_a_part_only_on_its_surface():
    part = (-0.49, -0.13, 0.30, 0.02)
    ctl = Controller(FakeURConfig(objects=[part], grip_tolerance_m=0.005, grip_timeout_s=0.2))
    g = ctl.gripper

    def tick(seconds: float) -> None:
        """Tick the gripper for `seconds` of wall time, the last tick after they passed."""
        t_end = ctl.now() + seconds
        while True:
            done = ctl.now() >= t_end
            g.tick()
            if done:
                return

    g.set("ACT", 1)
    tick(0.06)
    assert g.get("STA") == 3
    # The flange is 0.19 m above the part's top: no grip, OBJ 3 after the timeout.
    g.set("POS", 22)
    g.set("GTO", 1)
    assert g.get("OBJ") == 0
    tick(0.25)
    assert g.get("OBJ") == 3 and g.held is None
    # Put the TCP 3 mm above the surface with a tool offset: held (OBJ 1: beyond half the tolerance).
    ctl.tcp_offset = np.array(
        [0.0, 0.0, kin.matrix_to_pose(kin.forward(HOME_Q))[2] - part[2] - 0.003, 0, 0, 0]
    )
    g.set("POS", 22)
    tick(0.06)
    assert g.get("OBJ") == 1 and g.held is not None and g.get("POS") == 22
    assert g.lose_part() and g.get("OBJ") == 3 and g.get("POS") == 100
    # A lost part is not gripped again by the same request.
    tick(0.06)
    assert g.held is None and g.get("OBJ") == 3
