"""Device interfaces of the cell: `Arm`, `VacuumGripper`, `Camera`.

Every backend (the ur_rtde UR5e, the Robotiq AirPick socket, the simulated cell's arm, gripper and camera)
implements one of these, so the application cannot tell a simulated cell from a real one. Calling a device
that is not connected raises `NotConnectedError`. Devices are context managers (connect on enter,
disconnect on exit).

Poses are UR-style `[x, y, z, rx, ry, rz]` (metres, rotation vector in radians) in the robot base frame;
joint vectors are 6 radians, base to wrist 3.

Thread ownership: only the executor (`robot.executor`) calls the motion methods (`move_*`, `stop`);
state snapshots may be read from any thread.
"""

from __future__ import annotations

import abc
import functools
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal, ParamSpec, TypeVar

import numpy as np
import numpy.typing as npt

from core.frame import Frame

P = ParamSpec("P")
R = TypeVar("R")

Pose = npt.NDArray[np.float64]
"""[x, y, z, rx, ry, rz], shape (6,), base frame."""
Joints = npt.NDArray[np.float64]
"""Joint angles, shape (6,), radians."""


class DeviceError(RuntimeError):
    """A device failed or refused a request; the message says which and why."""


class NotConnectedError(DeviceError):
    """A device method was called while the device is not connected."""


def requires_connection(fn: Callable[P, R]) -> Callable[P, R]:
    """Guard a device method: raise NotConnectedError unless `self.is_connected`."""

    @functools.wraps(fn)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        self = args[0]
        if not self.is_connected:  # type: ignore[attr-defined]
            raise NotConnectedError(f"{type(self).__name__}.{fn.__name__}: device is not connected")
        return fn(*args, **kwargs)

    return wrapper


class Device(abc.ABC):
    """Something the cell connects to."""

    @abc.abstractmethod
    def connect(self) -> None: ...

    @abc.abstractmethod
    def disconnect(self) -> None: ...

    @property
    @abc.abstractmethod
    def is_connected(self) -> bool: ...

    def __enter__(self) -> Device:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.disconnect()


class InProcessDevice(Device):
    """A device with no link of its own (the simulated cell's, a recording, a test's): connecting only
    marks it usable, so that calls before `connect()` still raise NotConnectedError."""

    _connected: bool = False

    def connect(self) -> None:
        self._connected = True

    def disconnect(self) -> None:
        self._connected = False

    @property
    def is_connected(self) -> bool:
        return self._connected


@dataclass
class ArmState:
    """A snapshot of the arm."""

    q: Joints
    """Actual joint angles, (6,)."""
    tcp_pose: Pose
    """Actual TCP pose in the base frame, (6,)."""
    robot_mode: int = 7
    """UR robot mode (7 = RUNNING)."""
    safety_mode: int = 1
    """UR safety mode (1 = NORMAL, 3 = PROTECTIVE_STOP, 7 = SAFEGUARD_STOP...)."""
    protective_stop: bool = False
    emergency_stop: bool = False
    moving: bool = False
    timestamp: float = 0.0
    """Controller time, seconds; a value that stops advancing means a lost link."""
    link: Literal["up", "down", "connecting"] = "up"


MotionStatus = Literal["idle", "moving", "done", "failed"]


class Arm(Device):
    """A 6-axis arm. Moves are asynchronous: start one, then poll `motion_status()`."""

    @abc.abstractmethod
    def state(self) -> ArmState: ...

    @abc.abstractmethod
    def move_j(self, q: Joints, speed: float, acceleration: float) -> None:
        """Start a joint-space move to `q` (rad/s, rad/s^2)."""

    @abc.abstractmethod
    def move_l(self, pose: Pose, speed: float, acceleration: float) -> None:
        """Start a linear move of the TCP to `pose` (m/s, m/s^2)."""

    @abc.abstractmethod
    def move_until_contact(self, velocity: npt.NDArray[np.float64], acceleration: float) -> None:
        """Start a tool-speed move (6-vector, base frame) that ends at the first contact."""

    @abc.abstractmethod
    def motion_status(self) -> MotionStatus: ...

    @abc.abstractmethod
    def stop(self) -> None:
        """Stop any motion now (stopL/stopJ)."""

    @abc.abstractmethod
    def inverse_kinematics(self, pose: Pose, q_near: Joints) -> Joints | None:
        """A joint solution for `pose` near `q_near`, or None."""

    @abc.abstractmethod
    def is_pose_within_safety_limits(self, pose: Pose) -> bool: ...

    def set_tcp(self, offset: Pose) -> None:  # noqa: B027 - optional for backends without a TCP setting
        """Set the tool centre point offset from the flange."""

    def set_payload(self, mass_kg: float, cog: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:  # noqa: B027
        """Set the payload carried by the tool."""


ObjectStatus = Literal["regulating", "held", "none", "lost"]


@dataclass
class GripperState:
    """A snapshot of a vacuum gripper."""

    active: bool
    vacuum_on: bool
    object: ObjectStatus
    """regulating (OBJ 0), held (OBJ 1/2), none (OBJ 3, nothing gripped), lost (dropped during a hold)."""
    pressure_kpa: float = 0.0
    fault: int = 0
    extra: dict[str, Any] = field(default_factory=dict)
    """Backend details; `extra["why"]`, when a backend knows it, says in words why a grip failed or a part
    was lost (the executor adds it to the pick's reason)."""


class VacuumGripper(Device):
    @abc.abstractmethod
    def state(self) -> GripperState: ...

    @abc.abstractmethod
    def activate(self) -> None: ...

    @abc.abstractmethod
    def grip(self) -> None:
        """Switch the vacuum on (returns at once; confirm with `state().object`)."""

    @abc.abstractmethod
    def release(self) -> None:
        """Switch the vacuum off (returns at once; confirm with `state().object == "none"`)."""


class Camera(Device):
    """An RGB-D camera producing frames in the project's frame format.

    Real cameras (Azure Kinect through pyk4a, RealSense through pyrealsense2) plug in here: a later issue.
    """

    @abc.abstractmethod
    def capture(self) -> Frame:
        """One registered RGB-D frame (with `T_world_camera` when the camera is calibrated)."""
