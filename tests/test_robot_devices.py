"""The device backends on their own: the AirPick socket client and the UR5e supervisor's failure paths."""

from __future__ import annotations

import dataclasses
import socket
import threading
import time

import pytest

from core.config import CellConfig
from core.errors import ConfigError
from robot.devices import make_arm, make_gripper
from robot.fake_ur.process import _free_host, start_fake_ur
from robot.interfaces import DeviceError, NotConnectedError
from robot.robotiq import RobotiqAirPick
from robot.ur5e import UR5eArm, probe


@pytest.fixture
def silent_server():
    """The dashboard port (29999) of a free 127.0.0.N: accepts connections and never answers."""
    import random

    host = _free_host(random.Random())
    srv = socket.create_server((host, 29999))
    conns: list[socket.socket] = []
    stop = threading.Event()

    def accept() -> None:
        srv.settimeout(0.1)
        while not stop.is_set():
            try:
                conns.append(srv.accept()[0])
            except TimeoutError:
                continue

    t = threading.Thread(target=accept, daemon=True)
    t.start()
    try:
        yield host, srv.getsockname()[1]
    finally:
        stop.set()
        t.join()
        for c in conns:
            c.close()
        srv.close()


def test_gripper_socket_that_never_answers_times_out(silent_server):
    host, port = silent_server
    g = RobotiqAirPick(host, port=port, timeout_s=0.3)
    g.connect()
    t0 = time.monotonic()
    with pytest.raises(DeviceError, match="timed out"):
        g.state()
    assert time.monotonic() - t0 < 1.0
    g.disconnect()
    with pytest.raises(NotConnectedError):
        g.state()


def test_probe_names_the_silent_or_closed_port(silent_server):
    host, _ = silent_server
    assert probe(host, (29999,), timeout_s=0.3) == f"{host}:29999 accepted but did not answer within 0.3 s"
    assert probe(host, (30004, 29999), timeout_s=0.3).startswith(f"{host}:30004: ")  # nothing listens


def test_ur5e_connect_without_a_controller_is_one_clear_error():
    import random

    host = _free_host(random.Random())
    arm = UR5eArm(host, connect_timeout_s=1.0)
    t0 = time.monotonic()
    with pytest.raises(DeviceError, match=f"UR5e at {host}: {host}:30004: Connection refused"):
        arm.connect()
    assert time.monotonic() - t0 < 2.0
    assert not arm.is_connected
    with pytest.raises(NotConnectedError):
        arm.state()


def test_airpick_on_the_emulator_grips_only_a_part():
    with start_fake_ur(speed=10.0) as ur:
        g = RobotiqAirPick(ur.host)
        with g:
            g.activate()
            s = g.state()
            assert s.active and s.object == "none" and s.fault == 0
            g.grip()  # nothing under the cup: regulating, then no object
            assert g.state().object in ("regulating", "none")
            t0 = time.monotonic()
            while g.state().object != "none":
                assert time.monotonic() - t0 < 3.0
                time.sleep(0.02)
            g.release()
        assert not g.is_connected


def test_make_devices_follow_the_configuration():
    cfg = CellConfig()
    with pytest.raises(ConfigError, match="needs the simulated cell"):
        make_arm(cfg)
    with pytest.raises(ConfigError, match="needs the simulated cell"):
        make_gripper(cfg)
    cfg.robot = dataclasses.replace(cfg.robot, backend="ur5e", host="127.0.0.9")
    cfg.gripper = dataclasses.replace(cfg.gripper, backend="robotiq", host="127.0.0.9")
    arm, gripper = make_arm(cfg), make_gripper(cfg)
    assert isinstance(arm, UR5eArm) and arm.host == "127.0.0.9" and not arm.is_connected
    assert arm.tcp_offset[2] == pytest.approx(cfg.robot.tool_offset_m)
    assert isinstance(gripper, RobotiqAirPick) and gripper.host == "127.0.0.9"
