"""Configuration of the hardware and motion layer (`robot/`): the arm and its calibration, the vacuum
gripper, the camera and the pick executor.

Part of the typed cell configuration (`core.config`); every field's docstring is its documentation in
`cell.toml`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from core.config.perception import Vec3


@dataclass
class RobotConfig:
    """The arm, its calibration in the world and the application's speed caps."""

    backend: Literal["sim", "ur5e"] = "sim"
    """sim: the simulated cell's UR5e twin; ur5e: a real UR5e (or the fake-ur emulator) through ur_rtde."""
    host: str = "127.0.0.1"
    """Controller address for ur5e."""
    base_in_world: Vec3 = (0.0, -0.50, 0.0)
    """Position of the robot base in the world frame (axes aligned with the world), metres."""
    tool_offset_m: float = 0.12
    """Distance from the flange to the cup's lip along the tool z axis, metres."""
    max_joint_speed: float = 1.0
    """Joint-space speed cap, rad/s."""
    max_linear_speed: float = 0.25
    """Cartesian speed cap, m/s."""
    approach_speed: float = 0.05
    """Final approach speed cap, m/s."""
    joint_acceleration: float = 1.4
    """Joint-space acceleration of every moveJ, rad/s^2."""
    linear_acceleration: float = 0.5
    """Cartesian acceleration of every moveL, m/s^2."""
    max_tilt_deg: float = 35.0
    """Largest allowed tilt of the tool axis from vertical at contact."""
    max_misalignment_deg: float = 15.0
    """Largest angle between the tilt-limited tool axis and the surface normal at contact; a steeper
    surface is refused (the cup's bellows cannot seal further off its axis)."""
    approach_offset_m: float = 0.08
    """The approach pose lies this far from the contact point along the surface normal."""
    lift_m: float = 0.15
    """Lift height after the grip, metres."""
    carry_height_m: float = 0.35
    """World z of the cup's lip during the transfer (the lift goes at least lift_m above the contact and
    at least this high): a part hanging up to carry_height_m minus the bin's wall height below the cup clears
    the walls."""
    home_q: tuple[float, float, float, float, float, float] = (1.5708, -1.5708, 1.5708, -1.5708, -1.5708, 0.0)
    """Joint configuration the arm returns to between picks, radians."""


@dataclass
class GripperConfig:
    """The vacuum gripper."""

    backend: Literal["sim", "robotiq"] = "sim"
    """sim: the simulated suction cup; robotiq: an AirPick over the URCap socket (port 63352)."""
    host: str = "127.0.0.1"
    """Address of the Robotiq socket."""
    grip_timeout_s: float = 2.0
    """A grip not confirmed (OBJ 1 or 2) within this time fails."""
    vacuum_kpa: float = 50.0
    """Pressure difference of the vacuum, kPa (the simulated cell's holding force uses it)."""


@dataclass
class CameraConfig:
    """The RGB-D frame source."""

    backend: Literal["sim", "replay"] = "sim"
    """sim: the simulated cell's RGB-D camera; replay: frames of a recording. Real cameras: a later issue."""
    height_m: float = 0.5
    """Simulated camera height above the bin floor, metres (the paper's 0.5 / 1.0 / 1.5)."""


@dataclass
class ExecutorConfig:
    """The pick executor: approvals and picking mode."""

    approval_ttl_s: float = 60.0
    """An approval of a plan expires after this many seconds."""
    mode: Literal["manual", "automatic", "exception"] = "manual"
    """manual-approve, automatic, or approve-by-exception."""
    exception_min_score: float = 0.6
    """approve-by-exception: automatic only while the target's score is at least this."""
    exception_min_confidence: float = 0.6
    """approve-by-exception: and its label confidence is at least this."""
