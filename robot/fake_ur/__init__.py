"""A protocol-level UR5e controller emulator that the real, unmodified ur_rtde 1.6.5 client talks to.

`FakeUR(FakeURConfig(host=...)).start()` serves the dashboard (29999), the script ports (30001-30003), RTDE
(30004), the Robotiq URCap socket (63352) and a fault-injection control channel (29998) on one loopback
address, and runs our re-implementation of the `rtde_control` script's register handshake. Start it in its
own process (`seg2grasp fake-ur`, or `robot/fake_ur/process.py` in tests). See docs/fake-ur.md.
"""

from __future__ import annotations

from robot.fake_ur.control_script import EMULATED_COMMANDS, SCRIPT_COMMANDS, script_command_ids
from robot.fake_ur.controller import FakeURConfig, MoveRecord
from robot.fake_ur.server import FakeUR

__all__ = [
    "EMULATED_COMMANDS",
    "SCRIPT_COMMANDS",
    "FakeUR",
    "FakeURConfig",
    "MoveRecord",
    "script_command_ids",
]
