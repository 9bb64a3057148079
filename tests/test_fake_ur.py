"""The UR controller emulator driven by the real, unmodified ur_rtde 1.6.5 client.

Every test talks to a `seg2grasp fake-ur` subprocess (robot/fake_ur/process.py) through `rtde_control`,
`rtde_receive`, `rtde_io`, `dashboard_client` or a plain socket (the Robotiq URCap protocol and the
emulator's control channel).
"""

from __future__ import annotations

import socket
import threading
import time

import dashboard_client
import numpy as np
import pytest
import rtde_control
import rtde_io
import rtde_receive
import script_client

from robot import kinematics as kin
from robot.fake_ur import EMULATED_COMMANDS, SCRIPT_COMMANDS, script_command_ids

pytestmark = pytest.mark.slow

HOME = [0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0]
DOWN = [2.221441469079183, 2.221441469079183, 0.0]
"""Rotation vector of a tool pointing straight down (180 degrees about (1, 1, 0)/sqrt 2)."""


def wait_for(pred, timeout_s: float = 5.0, step_s: float = 0.01) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(step_s)
    return pred()


def dist(a, b) -> float:
    return float(np.linalg.norm(np.asarray(a[:3]) - np.asarray(b[:3])))


def reached(recv, target, tol_m: float = 1e-3) -> bool:
    """The TCP read back within `tol_m` of `target` (allowing the stream's few milliseconds of lag)."""
    return wait_for(lambda: dist(recv.getActualTCPPose(), target) < tol_m, 0.5, 0.002)


@pytest.fixture
def ur(fake_ur):
    return fake_ur(speed=10.0)


@pytest.fixture
def clients(ur):
    recv = rtde_receive.RTDEReceiveInterface(ur.host)
    ctrl = rtde_control.RTDEControlInterface(ur.host)
    yield ur, ctrl, recv
    ctrl.disconnect()
    recv.disconnect()


def test_connect_and_read_state(clients):
    ur, ctrl, recv = clients
    assert ctrl.isConnected() and recv.isConnected() and ctrl.isProgramRunning()
    assert wait_for(lambda: recv.getRuntimeState() == 2, 0.1)
    assert recv.getRobotMode() == 7 and recv.getSafetyMode() == 1
    assert not recv.isProtectiveStopped() and not recv.isEmergencyStopped()
    assert np.allclose(recv.getActualQ(), HOME)
    assert np.allclose(recv.getActualTCPPose(), kin.matrix_to_pose(kin.forward(HOME)), atol=1e-9)
    t0 = recv.getTimestamp()
    assert wait_for(lambda: recv.getTimestamp() > t0 + 0.05, 2.0)
    dash = dashboard_client.DashboardClient(ur.host)
    dash.connect(2000)
    assert dash.isConnected()
    assert "5.11" in dash.polyscopeVersion()
    assert dash.robotmode() == "Robotmode: RUNNING"
    assert dash.safetystatus() == "Safetystatus: NORMAL"
    assert dash.running()
    dash.disconnect()


def test_blocking_moves_reach_their_targets(clients):
    ur, ctrl, recv = clients
    start = recv.getActualTCPPose()
    target = [start[0] + 0.10, start[1] - 0.05, start[2] - 0.12, *start[3:]]
    assert ctrl.moveL(target, 0.25, 1.2)
    assert reached(recv, target)
    q_target = [0.3, -1.4, 1.4, -1.6, -1.57, 0.2]
    assert ctrl.moveJ(q_target, 1.0, 1.4)
    assert wait_for(lambda: np.allclose(recv.getActualQ(), q_target, atol=1e-4), 0.5, 0.002)
    pose = kin.matrix_to_pose(kin.forward([0.1, -1.5, 1.5, -1.6, -1.57, 0.0]))
    assert ctrl.moveJ_IK(list(pose), 1.0, 1.4)
    assert reached(recv, pose)
    q_fk = [0.0, -1.6, 1.6, -1.6, -1.57, 0.0]
    assert ctrl.moveL_FK(q_fk, 0.25, 1.2)
    assert reached(recv, kin.matrix_to_pose(kin.forward(q_fk)))
    moves = ur.query("moves")
    assert [m["type"] for m in moves] == ["moveL", "moveJ", "moveJ_IK", "moveL_FK"]
    assert all(m["result"] == "done" for m in moves)
    assert np.allclose(moves[0]["target"], target) and np.allclose(moves[1]["target"], q_target)
    # A 0.165 m line at 0.25 m/s and 1.2 m/s^2 takes about 0.87 s on the arm; at speed x10, about 0.09 s.
    assert 0.03 < moves[0]["ended"] - moves[0]["started"] < 0.5


def test_asynchronous_moves_report_progress(clients):
    ur, ctrl, recv = clients
    start = recv.getActualTCPPose()
    target = [start[0], start[1] + 0.25, start[2] - 0.05, *start[3:]]
    assert ctrl.moveL(target, 0.03, 0.5, True)  # 0.26 m at 0.3 m/s (x10): about 0.9 s
    status = ctrl.getAsyncOperationProgressEx()
    assert status.isAsyncOperationRunning(), "moveL(async) returned after the move"
    assert dist(recv.getActualTCPPose(), target) > 0.01
    assert wait_for(lambda: np.linalg.norm(recv.getActualTCPSpeed()[:3]) > 0.05, 0.5)
    direction = np.asarray(target[:3]) - np.asarray(start[:3])
    speed = np.asarray(recv.getActualTCPSpeed()[:3])
    assert np.dot(speed, direction) / (np.linalg.norm(speed) * np.linalg.norm(direction)) > 0.99
    assert wait_for(lambda: not ctrl.getAsyncOperationProgressEx().isAsyncOperationRunning(), 5.0)
    assert reached(recv, target)
    assert wait_for(lambda: not any(recv.getActualTCPSpeed()), 0.5)
    q_target = [-0.2, -1.6, 1.7, -1.7, -1.57, 0.0]
    assert ctrl.moveJ(q_target, 0.5, 1.0, True)
    assert ctrl.getAsyncOperationProgressEx().isAsyncOperationRunning()
    assert wait_for(lambda: not ctrl.getAsyncOperationProgressEx().isAsyncOperationRunning(), 5.0)
    assert wait_for(lambda: np.allclose(recv.getActualQ(), q_target, atol=1e-4), 0.5, 0.002)
    assert [m["asynchronous"] for m in ur.query("moves")] == [True, True]


def test_kinematics_and_safety_queries(clients):
    ur, ctrl, recv = clients
    q = [0.2, -1.3, 1.2, -1.5, -1.6, 0.4]
    pose = ctrl.getForwardKinematics(q, [0.0] * 6)
    assert np.allclose(pose, kin.matrix_to_pose(kin.forward(q)), atol=1e-9)
    assert np.allclose(ctrl.getForwardKinematics(), recv.getActualTCPPose(), atol=1e-9)
    q_ik = ctrl.getInverseKinematics(pose, q)
    assert np.allclose(q_ik, q, atol=1e-6)
    assert ctrl.getInverseKinematicsHasSolution(pose, q)
    far = [1.5, 0.0, 0.3, *DOWN]
    assert not ctrl.getInverseKinematicsHasSolution(far, HOME)
    assert ctrl.isPoseWithinSafetyLimits(pose)
    assert not ctrl.isPoseWithinSafetyLimits(far)
    below_plane = [-0.45, -0.13, -0.10, *DOWN]
    assert not ctrl.isPoseWithinSafetyLimits(below_plane)
    assert ctrl.isJointsWithinSafetyLimits(q)
    assert not ctrl.isJointsWithinSafetyLimits([7.0, -1.3, 1.2, -1.5, -1.6, 0.4])
    assert ctrl.isSteady()


def test_set_tcp_and_payload(clients):
    ur, ctrl, recv = clients
    flange = recv.getActualTCPPose()
    assert ctrl.setTcp([0.0, 0.0, 0.12, 0.0, 0.0, 0.0])
    assert np.allclose(ctrl.getTCPOffset(), [0.0, 0.0, 0.12, 0.0, 0.0, 0.0])
    assert wait_for(lambda: abs(recv.getActualTCPPose()[2] - (flange[2] - 0.12)) < 1e-9, 1.0)
    assert ctrl.setPayload(1.5, [0.0, 0.0, 0.05])
    assert wait_for(lambda: recv.getPayload() == 1.5, 1.0)
    assert np.allclose(recv.getPayloadCog(), [0.0, 0.0, 0.05])
    # A moveL now places the TCP (not the flange) on the target.
    tcp = recv.getActualTCPPose()
    target = [tcp[0] + 0.05, tcp[1], tcp[2] - 0.05, *tcp[3:]]
    assert ctrl.moveL(target, 0.25, 1.2)
    assert reached(recv, target)


def test_stopl_interrupts_a_move(fake_ur):
    ur = fake_ur(speed=1.0)
    ctrl = rtde_control.RTDEControlInterface(ur.host)
    recv = rtde_receive.RTDEReceiveInterface(ur.host)
    start = recv.getActualTCPPose()
    target = [start[0] + 0.3, start[1], start[2], *start[3:]]
    assert ctrl.moveL(target, 0.1, 0.5, True)
    time.sleep(0.5)
    ctrl.stopL(2.0)
    assert not ctrl.getAsyncOperationProgressEx().isAsyncOperationRunning()
    time.sleep(0.05)
    stopped_at = recv.getActualTCPPose()
    time.sleep(0.2)
    assert dist(recv.getActualTCPPose(), stopped_at) < 1e-6, "the arm kept moving after stopL"
    assert 0.01 < dist(stopped_at, start) < 0.15
    assert ctrl.isSteady()
    assert ur.query("moves")[0]["result"] == "stopped"
    ctrl.disconnect()
    recv.disconnect()


def test_protective_stops_and_the_unlock_rule(clients):
    ur, ctrl, recv = clients
    dash = dashboard_client.DashboardClient(ur.host)
    dash.connect(2000)
    # 1. The safety plane (z = -0.05 m in the base frame): a line down through it stops the arm.
    start = recv.getActualTCPPose()
    assert not ctrl.moveL([start[0], start[1], -0.2, *start[3:]], 0.25, 1.2)
    assert wait_for(lambda: recv.isProtectiveStopped() and recv.getSafetyMode() == 3, 0.1)
    assert recv.getActualTCPPose()[2] >= -0.05 - 1e-3
    assert dash.safetystatus() == "Safetystatus: PROTECTIVE_STOP"
    assert not ctrl.isProgramRunning()
    assert not ctrl.moveL(start, 0.25, 1.2), "a move was accepted during a protective stop"
    t_stop = time.monotonic()
    with pytest.raises(Exception, match="5s"):
        dash.unlockProtectiveStop()
    assert ctrl.reuploadScript()
    time.sleep(0.2)
    assert not ctrl.isProgramRunning(), "a program started during a protective stop"
    time.sleep(max(0.0, 5.2 - (time.monotonic() - t_stop)))
    dash.unlockProtectiveStop()
    assert wait_for(lambda: not recv.isProtectiveStopped(), 1.0)
    assert ctrl.reuploadScript()
    assert wait_for(ctrl.isProgramRunning, 2.0)
    assert ctrl.moveL(start, 0.25, 1.2)
    # 2. Injected through the control channel while a blocking move runs.
    result: list[bool] = []
    far = [start[0] + 0.25, start[1], start[2], *start[3:]]
    mover = threading.Thread(target=lambda: result.append(ctrl.moveL(far, 0.02, 0.5)))
    mover.start()
    assert wait_for(lambda: ur.query("state")["moving"], 2.0)
    assert ur.control("protective-stop") == "ok protective stop"
    mover.join(5.0)
    assert result == [False] and wait_for(recv.isProtectiveStopped, 0.1)
    assert dist(recv.getActualTCPPose(), far) > 0.05
    moves = ur.query("moves")
    assert moves[-1]["result"] == "protective_stop"
    dash.disconnect()


def test_emergency_stop_and_clear(clients):
    ur, ctrl, recv = clients
    assert ur.control("estop") == "ok emergency stop"
    assert wait_for(recv.isEmergencyStopped, 1.0)
    assert not ctrl.moveJ(HOME, 1.0, 1.0)
    assert ur.control("clear") == "ok cleared"
    assert wait_for(lambda: not recv.isEmergencyStopped() and recv.getRobotMode() == 7, 1.0)
    assert ctrl.reuploadScript()
    assert wait_for(ctrl.isProgramRunning, 2.0)
    assert ctrl.moveJ([0.1, *HOME[1:]], 1.0, 1.0)


def test_stop_script_and_trigger_protective_stop(clients):
    ur, ctrl, recv = clients
    assert ctrl.reuploadScript()  # while running: stop script, dashboard `stop`, upload
    assert wait_for(ctrl.isProgramRunning, 2.0) and ctrl.moveJ([0.1, *HOME[1:]], 1.0, 1.0)
    ctrl.stopScript()
    assert wait_for(lambda: not ctrl.isProgramRunning(), 1.0)
    assert ctrl.reuploadScript()
    assert wait_for(ctrl.isProgramRunning, 2.0)
    ctrl.triggerProtectiveStop()
    assert wait_for(recv.isProtectiveStopped, 1.0)
    assert any("triggerProtectiveStop" in text for _, text in ur.query("events"))


def test_power_on_and_brake_release_from_power_off(fake_ur):
    ur = fake_ur(extra_args=["--powered-off"])
    recv = rtde_receive.RTDEReceiveInterface(ur.host)
    assert recv.getRobotMode() == 3
    with pytest.raises(RuntimeError, match="control script"):
        rtde_control.RTDEControlInterface(ur.host)  # no program starts on an arm without power
    dash = dashboard_client.DashboardClient(ur.host)
    dash.connect(2000)
    dash.powerOn()
    assert wait_for(lambda: recv.getRobotMode() == 5, 1.0)
    dash.brakeRelease()
    assert wait_for(lambda: recv.getRobotMode() == 7, 1.0)
    ctrl = rtde_control.RTDEControlInterface(ur.host)
    assert ctrl.moveJ([0.1, *HOME[1:]], 1.0, 1.0)
    ctrl.disconnect()
    dash.disconnect()
    recv.disconnect()


def test_watchdog_stops_the_program_without_kicks(clients):
    ur, ctrl, recv = clients
    assert ctrl.setWatchdog(5.0)
    for _ in range(25):  # 0.5 s of kicks every 20 ms: more than twice the 0.2 s period
        ctrl.kickWatchdog()
        time.sleep(0.02)
    assert ctrl.isProgramRunning()
    assert wait_for(lambda: not ctrl.isProgramRunning(), 1.5)
    assert any("watchdog" in text for _, text in ur.query("events"))


def test_reconnect_after_the_emulator_restarts(clients):
    ur, ctrl, recv = clients
    ur.restart()
    assert wait_for(lambda: not recv.isConnected() or not ctrl.isConnected(), 3.0)
    assert recv.reconnect()
    if not ctrl.isConnected():
        assert ctrl.reconnect()
    assert wait_for(ctrl.isProgramRunning, 3.0)
    start = recv.getActualTCPPose()
    target = [start[0], start[1], start[2] - 0.05, *start[3:]]
    assert ctrl.moveL(target, 0.25, 1.2)
    assert reached(recv, target)


def test_a_second_control_client_is_refused(clients):
    ur, ctrl, recv = clients
    with pytest.raises(RuntimeError, match="already in use"):
        rtde_control.RTDEControlInterface(ur.host)
    assert ctrl.isConnected() and ctrl.moveJ([0.05, *HOME[1:]], 1.0, 1.0)


def test_digital_outputs_through_rtde_io(clients):
    ur, ctrl, recv = clients
    io = rtde_io.RTDEIOInterface(ur.host)
    assert io.setStandardDigitalOut(3, True)
    assert io.setToolDigitalOut(0, True)
    assert wait_for(lambda: recv.getActualDigitalOutputBits() == (1 << 3) | (1 << 16), 1.0)
    assert recv.getDigitalOutState(3)
    assert io.setStandardDigitalOut(3, False)
    assert wait_for(lambda: recv.getActualDigitalOutputBits() == 1 << 16, 1.0)
    # The speed slider scales motion: a moveJ at half the slider takes about twice as long.
    assert io.setSpeedSlider(0.5)
    assert wait_for(lambda: recv.getSpeedScaling() == 0.5, 1.0)
    assert ctrl.moveJ([0.5, *HOME[1:]], 1.0, 1.4)
    assert io.setSpeedSlider(1.0)
    assert wait_for(lambda: recv.getSpeedScaling() == 1.0, 1.0)
    assert ctrl.moveJ(HOME, 1.0, 1.4)
    slow, fast = (m["ended"] - m["started"] for m in ur.query("moves"))
    assert 1.5 < slow / fast < 2.6
    io.disconnect()


class Robotiq:
    """The URCap socket as a plain line protocol."""

    def __init__(self, host: str) -> None:
        self.sock = socket.create_connection((host, 63352), timeout=2.0)

    def set(self, *pairs: object) -> None:
        self.sock.sendall(("SET " + " ".join(str(p) for p in pairs) + "\n").encode())
        assert self.sock.recv(16) == b"ack"

    def get(self, var: str) -> int:
        self.sock.sendall(f"GET {var}\n".encode())
        name, value = self.sock.recv(64).decode().split()
        assert name == var
        return int(value)


def test_vacuum_grip_with_and_without_a_part(fake_ur):
    obj = (-0.45, -0.13, 0.10, 0.02)
    ur = fake_ur(speed=10.0, objects=[obj])
    ctrl = rtde_control.RTDEControlInterface(ur.host)
    recv = rtde_receive.RTDEReceiveInterface(ur.host)
    ctrl.setTcp([0.0, 0.0, 0.12, 0.0, 0.0, 0.0])
    grip = Robotiq(ur.host)
    assert grip.get("STA") == 0
    grip.set("ACT", 1)
    assert wait_for(lambda: grip.get("STA") == 3, 1.0)
    # No part under the cup: OBJ 0 while regulating, then 3 after the grip timeout (1 s).
    grip.set("MOD", 0, "POS", 22)
    grip.set("GTO", 1)
    assert grip.get("OBJ") == 0
    assert wait_for(lambda: grip.get("OBJ") == 3, 2.0)
    grip.set("POS", 255, "GTO", 1)
    # Over the part, cup on its surface: held.
    above = [obj[0], obj[1], obj[2] + 0.05, *DOWN]
    on_part = [obj[0], obj[1], obj[2] + 0.002, *DOWN]
    assert ctrl.moveL(above, 0.25, 1.2) and ctrl.moveL(on_part, 0.05, 1.0)
    grip.set("POS", 22, "GTO", 1)
    assert wait_for(lambda: grip.get("OBJ") in (1, 2), 1.0)
    assert grip.get("POS") < 100
    lift = [obj[0] + 0.1, obj[1], obj[2] + 0.2, *DOWN]
    assert ctrl.moveL(lift, 0.25, 1.2)
    held = ur.query("objects")[0]
    assert dist(held["position"], [lift[0], lift[1], lift[2] - 0.002]) < 1e-3, (
        "the part did not follow the cup"
    )
    assert grip.get("OBJ") in (1, 2)
    # Part lost during the transfer.
    assert ur.control("lose-part") == "ok part lost"
    assert grip.get("OBJ") == 3
    assert ur.control("lose-part") == "error no part is held"
    assert reached(recv, lift)
    ctrl.disconnect()
    recv.disconnect()


def test_move_until_contact_stops_on_a_part(fake_ur):
    obj = (-0.49, -0.13, 0.30, 0.03)
    ur = fake_ur(speed=5.0, objects=[obj])
    ctrl = rtde_control.RTDEControlInterface(ur.host)
    recv = rtde_receive.RTDEReceiveInterface(ur.host)
    assert recv.getActualTCPPose()[2] > 0.45
    # The client refuses a command until its status stream reports the uploaded script running (a clean
    # clone's run beside four busy processes met the first command before that report).
    assert wait_for(ctrl.isProgramRunning, 10.0)
    assert ctrl.moveUntilContact([0.0, 0.0, -0.05, 0.0, 0.0, 0.0])
    tcp = recv.getActualTCPPose()
    assert abs(tcp[2] - obj[2]) < 2e-3
    assert ur.query("moves")[-1]["result"] == "contact"
    ctrl.disconnect()
    recv.disconnect()


def test_hang_and_drop(ur):
    recv = rtde_receive.RTDEReceiveInterface(ur.host)
    assert ur.control("hang") == "ok hanging"
    time.sleep(0.05)
    t0 = recv.getTimestamp()
    time.sleep(0.2)
    assert recv.getTimestamp() == t0, "data kept flowing while hung"
    with socket.create_connection((ur.host, 29999), timeout=2.0) as s:
        s.settimeout(0.5)
        with pytest.raises(TimeoutError):
            s.recv(100)
    assert ur.control("clear") == "ok cleared"
    assert wait_for(lambda: recv.getTimestamp() > t0, 1.0)
    assert ur.control("drop").startswith("ok dropped")
    assert wait_for(lambda: not recv.isConnected(), 2.0)
    assert recv.reconnect() and wait_for(lambda: recv.getRobotMode() == 7, 0.5)
    # Offline: nothing listens (the client's constructor fails at once), then the controller returns.
    assert ur.control("offline") == "ok offline"
    assert wait_for(lambda: not recv.isConnected(), 2.0)
    with pytest.raises(RuntimeError, match="Could not connect"):
        rtde_receive.RTDEReceiveInterface(ur.host)
    assert ur.control("online") == "ok online"
    assert recv.reconnect() and wait_for(lambda: recv.getRobotMode() == 7, 0.5)


def test_bad_requests_get_one_line_answers(ur, capsys):
    from app.cli import main

    assert main(["fake-ur", "--host", ur.host, "--send", "ping"]) == 0
    assert capsys.readouterr().out == "ok pong\n"
    assert main(["fake-ur", "--host", ur.host, "--send", "bogus"]) == 2
    assert (
        capsys.readouterr().err
        == "error: fake-ur answered: error unknown command 'bogus' (see docs/fake-ur.md)\n"
    )
    assert ur.control("object 1 2").startswith("error bad arguments for object")
    assert ur.control("object 1 2 3 -0.01").startswith("error bad arguments")
    assert ur.control("speed -1").startswith("error bad arguments for speed")
    assert ur.control("teleport").startswith("error unknown command 'teleport'")
    assert ur.control("lose-part") == "error no part is held"
    assert ur.control("ping") == "ok pong"
    with socket.create_connection((ur.host, 29999), timeout=2.0) as s:
        f = s.makefile("rwb")
        assert f.readline() == b"Connected: Universal Robots Dashboard Server\n"
        f.write(b"fly away\n")
        f.flush()
        assert f.readline() == b"could not understand: 'fly away'\n"
    grip = Robotiq(ur.host)
    grip.sock.sendall(b"SET NOPE 1\n")
    assert grip.sock.recv(16) == b"?"
    grip.sock.sendall(b"GET NOPE\n")
    assert grip.sock.recv(16) == b"?"


def test_canary_the_installed_clients_command_ids(clients):
    """Fails when an upgraded ur_rtde dispatches on command ids the emulator does not know."""
    ur, ctrl, recv = clients
    script = script_client.ScriptClient(ur.host, 5, 11).getScript()
    assert script_command_ids(script) == set(SCRIPT_COMMANDS)
    uploaded = ur.query("script")
    assert set(uploaded["command_ids"]) == set(SCRIPT_COMMANDS)
    # Everything a pick cycle uses is emulated, not only acknowledged.
    assert {
        1,
        2,
        3,
        4,
        17,
        29,
        30,
        31,
        33,
        34,
        35,
        36,
        37,
        40,
        43,
        44,
        46,
        47,
        51,
        60,
        61,
        65,
    } <= EMULATED_COMMANDS


def test_cli_rejects_bad_flags(capsys):
    from app.cli import main

    assert main(["fake-ur", "--host", "10.1.2.3"]) == 2
    assert "loopback" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["fake-ur", "--object", "1,2"])
    assert exc.value.code == 2
    assert "x,y,z[,radius]" in capsys.readouterr().err
