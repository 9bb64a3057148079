"""A kinematic arm and an instant gripper: the robot interfaces without physics or protocol.

`KinematicArm` implements `robot.interfaces.Arm` with the project's UR5e kinematics and time-interpolated
joint motion (`speedup` times faster than planned); `InstantGripper` holds whatever it grips at once. The
planner's and executor's unit tests and `bench/bench_robot.py` drive the executor with them; the
integration tests use the real ur_rtde client against the fake-ur emulator instead. A test may set the
arm's safety flags and its `safe` predicate, and make the gripper lose its part (`drop`).

Threads: the motion methods belong to the executor's thread; `state()` may be read from any thread (a lock
guards the trajectory).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np

from robot import kinematics
from robot.interfaces import (
    Arm,
    ArmState,
    GripperState,
    InProcessDevice,
    Joints,
    MotionStatus,
    ObjectStatus,
    Pose,
    VacuumGripper,
    requires_connection,
)


class KinematicArm(InProcessDevice, Arm):
    def __init__(self, q: Joints, tool_offset_m: float, speedup: float = 20.0) -> None:
        self.q = np.asarray(q, float)
        self.tool = kinematics.tool_matrix(tool_offset_m)
        self.speedup = speedup
        self.moves: list[tuple[str, np.ndarray]] = []
        self.protective_stop = False
        self.robot_mode = 7
        self.safe: Callable[[Pose], bool] = lambda pose: True
        self._traj: tuple[np.ndarray, np.ndarray, float, float] | None = None
        self._lock = threading.Lock()

    def _advance(self) -> np.ndarray:
        with self._lock:
            if self._traj is None:
                return self.q.copy()
            q0, q1, t0, dur = self._traj
            f = min(1.0, (time.monotonic() - t0) / dur)
            q = q0 + f * (q1 - q0)
            if f >= 1.0:
                self.q, self._traj = q1.copy(), None
            return q

    @requires_connection
    def state(self) -> ArmState:
        q = self._advance()
        return ArmState(
            q=q,
            tcp_pose=kinematics.matrix_to_pose(kinematics.forward(q, self.tool)),
            robot_mode=self.robot_mode,
            safety_mode=3 if self.protective_stop else 1,
            protective_stop=self.protective_stop,
            moving=self._traj is not None,
        )

    def _go(self, q1: Joints, dur: float) -> None:
        q0 = self._advance()
        with self._lock:
            self.q = q0
            self._traj = (q0, np.asarray(q1, float), time.monotonic(), max(dur / self.speedup, 1e-3))

    @requires_connection
    def move_j(self, q: Joints, speed: float, acceleration: float) -> None:
        self.moves.append(("move_j", np.array(q, float)))
        self._go(q, float(np.abs(np.asarray(q) - self._advance()).max()) / speed)

    @requires_connection
    def move_l(self, pose: Pose, speed: float, acceleration: float) -> None:
        self.moves.append(("move_l", np.array(pose, float)))
        q0 = self._advance()
        q1 = self.inverse_kinematics(pose, q0)
        assert q1 is not None, "move_l to an unreachable pose"
        tcp = kinematics.matrix_to_pose(kinematics.forward(q0, self.tool))
        self._go(q1, float(np.linalg.norm(np.asarray(pose[:3]) - tcp[:3])) / speed)

    def move_until_contact(self, velocity: np.ndarray, acceleration: float) -> None:
        raise NotImplementedError("the kinematic arm has no contact sensing")

    def motion_status(self) -> MotionStatus:
        if not self.moves:
            return "idle"
        self._advance()
        return "moving" if self._traj is not None else "done"

    def stop(self) -> None:
        q = self._advance()
        with self._lock:
            self.q, self._traj = q, None

    def inverse_kinematics(self, pose: Pose, q_near: Joints) -> Joints | None:
        flange = kinematics.pose_to_matrix(pose) @ np.linalg.inv(self.tool)
        return kinematics.inverse(flange, q_near)

    def is_pose_within_safety_limits(self, pose: Pose) -> bool:
        return self.safe(pose)


class InstantGripper(InProcessDevice, VacuumGripper):
    """Holds whatever it grips at once, unless `holds` is False; `drop()` loses the part."""

    def __init__(self) -> None:
        self.active = False
        self.vacuum = False
        self.obj: ObjectStatus = "none"
        self.holds = True

    def state(self) -> GripperState:
        return GripperState(self.active, self.vacuum, self.obj)

    def activate(self) -> None:
        self.active = True

    def grip(self) -> None:
        self.vacuum = True
        self.obj = "held" if self.holds else "regulating"

    def release(self) -> None:
        self.vacuum = False
        self.obj = "none"

    def drop(self) -> None:
        self.obj = "lost"
