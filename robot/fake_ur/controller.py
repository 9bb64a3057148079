"""The emulated controller's state: joints, motion, safety, IO, registers and the vacuum gripper.

One `Controller` per emulator. Its tick thread (`run_ticks`, 250 Hz) advances the current motion, checks
the safety plane, the RTDE watchdog and the gripper. Every other thread (RTDE
connections, the control-script interpreter, the dashboard, the Robotiq socket, the control channel) reads
and writes through the methods here, which take `self.lock` (one re-entrant lock guards everything).

Units: metres, radians, seconds. Poses are `[x, y, z, rx, ry, rz]` of the TCP in the robot base frame;
joint vectors have shape (6,). Objects (parts the cup can hold) are given in the base frame too.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation, Slerp

from robot import kinematics as kin
from robot.fake_ur.vacuum import VacuumGripper

Vec = npt.NDArray[np.float64]

# UR robot modes, safety modes and runtime states (RTDE `robot_mode`, `safety_mode`, `runtime_state`).
ROBOT_MODE_POWER_OFF = 3
ROBOT_MODE_IDLE = 5
ROBOT_MODE_RUNNING = 7
SAFETY_NORMAL = 1
SAFETY_PROTECTIVE_STOP = 3
SAFETY_ROBOT_EMERGENCY_STOP = 7
RUNTIME_STOPPED = 1
RUNTIME_PLAYING = 2

HOME_Q = np.array([0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0])
"""Start joints: the flange points down above the bin, about 0.37 m above the base."""

TICK_S = 0.004
UNLOCK_DELAY_S = 5.0
"""The dashboard refuses `unlock protective stop` this long after the stop (as a real controller does)."""


@dataclass
class FakeURConfig:
    """How one emulator instance behaves."""

    host: str = "127.0.0.2"
    """Loopback address every port binds (ur_rtde fixes the ports, so instances need distinct hosts)."""
    speed: float = 1.0
    """Time factor K: every motion runs K times faster than the real arm would."""
    control_port: int = 29998
    """The fault-injection and query channel (line-based TCP on `host`)."""
    safety_plane_z: float = -0.05
    """A TCP or flange below this base-frame z raises a protective stop."""
    objects: list[tuple[float, float, float, float]] = field(default_factory=list)
    """Parts the cup can grip: (x, y, z, radius) in the base frame; z is the top surface."""
    grip_tolerance_m: float = 0.005
    """A grip succeeds when the TCP lies within this distance above an object's top surface."""
    grip_timeout_s: float = 1.0
    """Without a part under the cup, OBJ reads 0 (regulating) this long, then 3 (no object)."""
    initial_q: tuple[float, ...] = tuple(HOME_Q)
    max_frequency: float = 500.0
    """Data packages are sent at the recipe's frequency, capped here."""
    serial_number: str = "20255500001"
    powered_off: bool = False
    """Start powered off (robot mode 3): the dashboard's `power on` and `brake release` make it RUNNING."""


@dataclass
class MoveRecord:
    """One move the emulator executed (the control channel's `moves` query returns these)."""

    seq: int
    type: str
    """moveJ, moveJ_IK, moveL, moveL_FK or moveUntilContact."""
    target: list[float]
    """Joints for moveJ / moveL_FK, TCP pose for moveJ_IK / moveL, the speed vector for moveUntilContact."""
    speed: float
    acceleration: float
    asynchronous: bool
    started: float
    """Controller time (s since the emulator started)."""
    ended: float | None = None
    result: str = "running"
    """running, done, stopped, protective_stop, emergency_stop, watchdog, contact, program_stopped."""

    def to_json(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass
class _Motion:
    """A path q(u), u in [0, length], followed with a trapezoidal speed law."""

    path: Callable[[float], Vec]
    length: float
    vmax: float
    amax: float
    record: MoveRecord
    u: float = 0.0
    v: float = 0.0
    stop_decel: float | None = None
    done: bool = False


@dataclass
class _SpeedMotion:
    """moveUntilContact: a base-frame TCP velocity held until contact."""

    xd: Vec
    amax: float
    record: MoveRecord
    scale: float = 0.0
    stop_decel: float | None = None
    done: bool = False
    contact: bool = False


class ControllerFault(Exception):
    """The control script hit a runtime error (IK failure, singular path); the program stops."""


class Controller:
    """Emulated robot state. Thread-safe: every public method takes `self.lock`."""

    def __init__(self, config: FakeURConfig) -> None:
        self.config = config
        self.lock = threading.RLock()
        self.changed = threading.Condition(self.lock)
        self.t0 = time.monotonic()
        self.q = np.array(config.initial_q, dtype=float)
        self.qd = np.zeros(6)
        self.tcp_speed = np.zeros(6)
        """TCP twist in the base frame: (vx, vy, vz, wx, wy, wz)."""
        self.tcp_offset = np.zeros(6)
        self.payload_mass = 0.0
        self.payload_cog = [0.0, 0.0, 0.0]
        self.robot_mode = ROBOT_MODE_POWER_OFF if config.powered_off else ROBOT_MODE_RUNNING
        self.safety_mode = SAFETY_NORMAL
        self.protective_stop_time: float | None = None
        self.program_running = False
        self.program_generation = 0
        """Incremented whenever a program starts or stops, so an interpreter can tell it was stopped."""
        self.program_name = "<unnamed>"
        self.digital_out = 0
        self.digital_in = 0
        self.speed_slider = 1.0
        self.in_int = [0] * 48
        self.in_double = [0.0] * 48
        self.in_bit = [False] * 128
        self.out_int = [0] * 48
        self.out_double = [0.0] * 48
        self.motion: _Motion | _SpeedMotion | None = None
        self.moves: list[MoveRecord] = []
        self.events: list[tuple[float, str]] = []
        self.watchdog_register: str | None = None
        self.watchdog_period: float | None = None
        self.watchdog_last_kick = 0.0
        self.hang = False
        self.objects: list[dict[str, Any]] = [
            {"id": i, "position": [x, y, z], "radius": r} for i, (x, y, z, r) in enumerate(config.objects)
        ]
        self._next_object_id = len(self.objects)
        self.gripper = VacuumGripper(self)
        self._stop = threading.Event()
        self._snapshot: dict[str, Any] | None = None
        self._snapshot_at = 0.0
        self._motion_clock: float | None = None

    # ----- time, events ---------------------------------------------------------------------------
    def now(self) -> float:
        """Controller time: seconds since the emulator started."""
        return time.monotonic() - self.t0

    def log(self, text: str) -> None:
        with self.lock:
            self.events.append((round(self.now(), 4), text))
            del self.events[:-500]

    # ----- kinematics -----------------------------------------------------------------------------
    def tool(self) -> kin.Mat4:
        return kin.pose_to_matrix(self.tcp_offset)

    def tcp_pose(self, q: npt.ArrayLike | None = None, tcp: npt.ArrayLike | None = None) -> Vec:
        tool = self.tool() if tcp is None else kin.pose_to_matrix(tcp)
        return kin.matrix_to_pose(kin.forward(self.q if q is None else q, tool))

    def ik(self, pose: npt.ArrayLike, q_near: npt.ArrayLike | None = None) -> Vec | None:
        """Joints reaching TCP `pose` nearest `q_near` (default: the actual joints), or None."""
        flange = kin.pose_to_matrix(pose) @ np.linalg.inv(self.tool())
        return kin.inverse(flange, self.q if q_near is None else q_near)

    def above_safety_plane(self, q: npt.ArrayLike) -> bool:
        frames = kin.link_frames(q)
        tcp_z = (frames[-1] @ self.tool())[2, 3]
        return bool(min(tcp_z, frames[-1][2, 3], frames[4][2, 3]) >= self.config.safety_plane_z)

    # ----- state flags ----------------------------------------------------------------------------
    @property
    def protective_stopped(self) -> bool:
        return self.safety_mode == SAFETY_PROTECTIVE_STOP

    @property
    def emergency_stopped(self) -> bool:
        return self.safety_mode == SAFETY_ROBOT_EMERGENCY_STOP

    def can_move(self) -> bool:
        return self.robot_mode == ROBOT_MODE_RUNNING and self.safety_mode == SAFETY_NORMAL

    def robot_status_bits(self) -> int:
        power = self.robot_mode >= 4
        return int(power) | (int(self.program_running) << 1)

    def safety_status_bits(self) -> int:
        bits = 0
        if self.safety_mode == SAFETY_NORMAL:
            bits |= 1
        if self.protective_stopped:
            bits |= 1 << 2 | 1 << 10
        if self.emergency_stopped:
            bits |= 1 << 6 | 1 << 7 | 1 << 10
        return bits

    def runtime_state(self) -> int:
        return RUNTIME_PLAYING if self.program_running else RUNTIME_STOPPED

    # ----- programs -------------------------------------------------------------------------------
    def start_program(self, name: str) -> int | None:
        """Mark a program running; returns its generation (the interpreter stops when it changes).

        None when the robot cannot run programs now (powered off, brakes held, a protective or emergency
        stop): a real controller refuses to start a program then.
        """
        with self.lock:
            self.stop_program("replaced by a new program")
            if not self.can_move():
                self.log(
                    f"program {name} not started: robot mode {self.robot_mode}, safety {self.safety_mode}"
                )
                return None
            self.program_running = True
            self.program_generation += 1
            self.program_name = name
            self.log(f"program {name} started")
            self.changed.notify_all()
            return self.program_generation

    def stop_program(self, reason: str, move_result: str = "program_stopped") -> None:
        """Stop the running program (and its motion), as `stop` on the dashboard does."""
        with self.lock:
            if not self.program_running:
                return
            self.program_running = False
            self.program_generation += 1
            self.watchdog_period = None
            self._end_motion(move_result)
            self.log(f"program {self.program_name} stopped: {reason}")
            self.changed.notify_all()

    def program_alive(self, generation: int) -> bool:
        with self.lock:
            return self.program_running and self.program_generation == generation

    # ----- safety events --------------------------------------------------------------------------
    def protective_stop(self, reason: str) -> None:
        with self.lock:
            if self.emergency_stopped or self.protective_stopped:
                return
            self.safety_mode = SAFETY_PROTECTIVE_STOP
            self.protective_stop_time = self.now()
            self._end_motion("protective_stop")
            self.log(f"protective stop: {reason}")
            self.stop_program("protective stop")

    def emergency_stop(self, reason: str) -> None:
        with self.lock:
            self.safety_mode = SAFETY_ROBOT_EMERGENCY_STOP
            self._end_motion("emergency_stop")
            self.robot_mode = ROBOT_MODE_POWER_OFF
            self.log(f"emergency stop: {reason}")
            self.stop_program("emergency stop")

    def release_emergency_stop(self) -> bool:
        """The e-stop button released: safety back to normal, the arm stays powered off."""
        with self.lock:
            if not self.emergency_stopped:
                return False
            self.safety_mode = SAFETY_NORMAL
            self.log("emergency stop released (robot powered off)")
            return True

    def unlock_protective_stop(self) -> str:
        """The dashboard's `unlock protective stop`: the reply line."""
        with self.lock:
            if not self.protective_stopped:
                return "Protective stop releasing"
            assert self.protective_stop_time is not None
            if self.now() - self.protective_stop_time < UNLOCK_DELAY_S:
                return (
                    "Cannot unlock protective stop until 5s after occurrence. "
                    "Always inspect cause of protective stop before unlocking"
                )
            self.safety_mode = SAFETY_NORMAL
            self.protective_stop_time = None
            self.log("protective stop unlocked")
            return "Protective stop releasing"

    def power_on(self) -> None:
        with self.lock:
            if self.robot_mode == ROBOT_MODE_POWER_OFF and not self.emergency_stopped:
                self.robot_mode = ROBOT_MODE_IDLE

    def power_off(self) -> None:
        with self.lock:
            self._end_motion("stopped")
            self.stop_program("power off")
            self.robot_mode = ROBOT_MODE_POWER_OFF

    def brake_release(self) -> None:
        with self.lock:
            if self.robot_mode == ROBOT_MODE_IDLE:
                self.robot_mode = ROBOT_MODE_RUNNING

    # ----- registers and IO -----------------------------------------------------------------------
    def write_inputs(self, fields: dict[str, Any]) -> None:
        """Apply one input data package (RTDE thread)."""
        with self.lock:
            for name, value in fields.items():
                if name.startswith("input_int_register_"):
                    self.in_int[int(name.rsplit("_", 1)[1])] = int(value)
                elif name.startswith("input_double_register_"):
                    self.in_double[int(name.rsplit("_", 1)[1])] = float(value)
                elif name.startswith("input_bit_register_"):
                    self.in_bit[int(name.rsplit("_", 1)[1])] = bool(value)
                if name == self.watchdog_register:
                    self.watchdog_last_kick = self.now()
            for prefix, shift, width in (("standard", 0, 8), ("configurable", 8, 8), ("tool", 16, 2)):
                mask = int(fields.get(f"{prefix}_digital_output_mask", 0)) & ((1 << width) - 1)
                if mask:
                    value = int(fields.get(f"{prefix}_digital_output", 0))
                    self.digital_out = (self.digital_out & ~(mask << shift)) | ((value & mask) << shift)
            if int(fields.get("speed_slider_mask", 0)) & 1:
                self.speed_slider = min(1.0, max(0.0, float(fields.get("speed_slider_fraction", 1.0))))
            self.changed.notify_all()

    def output_values(self) -> dict[str, Any]:
        """The dynamic output fields, one snapshot (RTDE writer threads); cached for 0.5 ms."""
        with self.lock:
            now = time.monotonic()
            if self._snapshot is not None and now - self._snapshot_at < 0.0005:
                return self._snapshot
            self._snapshot = self._output_values()
            self._snapshot_at = now
            return self._snapshot

    def _output_values(self) -> dict[str, Any]:
        with self.lock:
            tcp = self.tcp_pose()
            frames = kin.link_frames(self.q)
            return {
                "timestamp": self.now(),
                "target_q": list(self.q),
                "actual_q": list(self.q),
                "target_qd": list(self.qd),
                "actual_qd": list(self.qd),
                "actual_TCP_speed": list(self.tcp_speed),
                "target_TCP_speed": list(self.tcp_speed),
                "actual_TCP_pose": list(tcp),
                "target_TCP_pose": list(tcp),
                "robot_mode": self.robot_mode,
                "joint_mode": [253 if self.robot_mode == ROBOT_MODE_RUNNING else 255] * 6,
                "safety_mode": self.safety_mode,
                "safety_status": self.safety_mode,
                "runtime_state": self.runtime_state(),
                "robot_status_bits": self.robot_status_bits(),
                "safety_status_bits": self.safety_status_bits(),
                "actual_digital_output_bits": self.digital_out,
                "actual_digital_input_bits": self.digital_in,
                "speed_scaling": self.speed_slider,
                "target_speed_fraction": self.speed_slider,
                "payload": self.payload_mass,
                "payload_cog": list(self.payload_cog),
                "elbow_position": list(frames[2][:3, 3]),
                "actual_main_voltage": 48.0,
                "actual_robot_voltage": 48.0 if self.robot_mode >= 4 else 0.0,
                "joint_temperatures": [35.0] * 6,
                "actual_joint_voltage": [48.0] * 6,
                "tool_output_voltage": 24,
                "tool_temperature": 32.0,
                "_out_int": list(self.out_int),
                "_out_double": list(self.out_double),
                "_in_int": list(self.in_int),
                "_in_double": list(self.in_double),
            }

    # ----- motion ---------------------------------------------------------------------------------
    def _record(self, kind: str, target: npt.ArrayLike, v: float, a: float, asynchronous: bool) -> MoveRecord:
        rec = MoveRecord(
            len(self.moves) + 1, kind, [float(x) for x in target], v, a, asynchronous, self.now()
        )
        self.moves.append(rec)
        self.log(f"{kind} #{rec.seq} to {np.round(rec.target, 4).tolist()} v={v:g} a={a:g}")
        return rec

    def start_move_j(
        self, kind: str, q_target: Vec, target: npt.ArrayLike, v: float, a: float, asynchronous: bool
    ) -> MoveRecord:
        """A joint-space move (movej). Raises ControllerFault when the robot cannot move."""
        with self.lock:
            self._require_motion_allowed()
            q0 = self.q.copy()
            dq = q_target - q0
            length = float(np.abs(dq).max())
            rec = self._record(kind, target, v, a, asynchronous)
            self._set_motion(_Motion(lambda u: q0 + dq * (u / length if length else 1.0), length, v, a, rec))
            return rec

    def start_move_l(
        self, kind: str, pose: npt.ArrayLike, target: npt.ArrayLike, v: float, a: float, asynchronous: bool
    ) -> MoveRecord:
        """A linear TCP move (movel): the Cartesian line sampled every 5 mm and solved for joints."""
        with self.lock:
            self._require_motion_allowed()
            p0 = self.tcp_pose()
            p1 = np.asarray(pose, dtype=float)
            trans = float(np.linalg.norm(p1[:3] - p0[:3]))
            rots = Rotation.from_rotvec([p0[3:], p1[3:]])
            angle = float((rots[1] * rots[0].inv()).magnitude())
            length = max(trans, 0.1 * angle)
            n = int(min(400, max(2, math.ceil(length / 0.005) + 1)))
            slerp = Slerp([0.0, 1.0], rots)
            qs = [self.q.copy()]
            for s in np.linspace(0.0, 1.0, n)[1:]:
                pose_s = np.concatenate([p0[:3] + s * (p1[:3] - p0[:3]), slerp([s]).as_rotvec()[0]])
                q = self.ik(pose_s, qs[-1])
                if q is None or np.abs(q - qs[-1]).max() > 0.6:
                    raise ControllerFault(
                        f"movel: no continuous inverse kinematics along the line at s={s:.2f}"
                    )
                qs.append(q)
            table = np.array(qs)
            rec = self._record(kind, target, v, a, asynchronous)

            def path(u: float) -> Vec:
                x = (u / length if length else 1.0) * (n - 1)
                i = min(int(x), n - 2)
                f = x - i
                return table[i] * (1 - f) + table[i + 1] * f

            self._set_motion(_Motion(path, length, v, a, rec))
            return rec

    def start_speed_until_contact(self, xd: Vec, a: float) -> MoveRecord:
        with self.lock:
            self._require_motion_allowed()
            rec = self._record("moveUntilContact", xd, float(np.linalg.norm(xd[:3])), a, False)
            self._set_motion(_SpeedMotion(np.asarray(xd, dtype=float), a, rec))
            return rec

    def _require_motion_allowed(self) -> None:
        if not self.can_move():
            raise ControllerFault("the robot is not running or not in normal safety mode")

    def _set_motion(self, motion: _Motion | _SpeedMotion) -> None:
        if self.motion is not None and not self.motion.done:
            self._end_motion("stopped")
        self.motion = motion
        self._motion_clock = time.monotonic()

    def stop_motion(self, decel: float) -> None:
        """stopl / stopj: decelerate the current motion to rest at `decel` (path units/s^2)."""
        with self.lock:
            if self.motion is not None and not self.motion.done:
                self.motion.stop_decel = max(decel, 1e-3)

    def motion_active(self) -> bool:
        with self.lock:
            return self.motion is not None and not self.motion.done

    def _end_motion(self, result: str) -> None:
        m = self.motion
        if m is not None and not m.done:
            m.done = True
            m.record.result = result
            m.record.ended = self.now()
            self.qd = np.zeros(6)
            self.tcp_speed = np.zeros(6)
            self.log(f"move #{m.record.seq} ended: {result}")
        self.changed.notify_all()

    def is_steady(self) -> bool:
        with self.lock:
            return (self.motion is None or self.motion.done) and not np.any(self.qd)

    # ----- objects --------------------------------------------------------------------------------
    def add_object(self, x: float, y: float, z: float, radius: float) -> int:
        with self.lock:
            oid = self._next_object_id
            self._next_object_id += 1
            self.objects.append({"id": oid, "position": [x, y, z], "radius": radius})
            return oid

    def clear_objects(self) -> None:
        with self.lock:
            self.objects = []
            self.gripper.held = None

    def object_under_tcp(self, tolerance: float) -> dict[str, Any] | None:
        """An object whose top surface lies at most `tolerance` below the TCP, within its radius."""
        p = self.tcp_pose()[:3]
        for obj in self.objects:
            if obj is self.gripper.held:
                continue
            c = np.asarray(obj["position"])
            if math.hypot(*(p[:2] - c[:2])) <= obj["radius"] and -0.002 <= p[2] - c[2] <= tolerance:
                return obj
        return None

    # ----- the tick thread ------------------------------------------------------------------------
    def run_ticks(self) -> None:
        """The controller's 250 Hz loop (its own thread) until `shutdown()`."""
        last = time.monotonic()
        while not self._stop.is_set():
            time.sleep(TICK_S)
            with self.lock:
                # Measured under the lock: time spent waiting for it (a move being planned) counts here.
                now = time.monotonic()
                dt = now - last
                last = now
                if self.hang:
                    continue
                self._tick_motion(dt)
                self._tick_watchdog()
                self.gripper.tick()
                self.changed.notify_all()

    def shutdown(self) -> None:
        self._stop.set()

    def _tick_watchdog(self) -> None:
        if self.watchdog_period is None or not self.program_running:
            return
        if self.now() - self.watchdog_last_kick > self.watchdog_period:
            self.log(f"RTDE watchdog: {self.watchdog_register} not written for {self.watchdog_period:.3f} s")
            self.stop_program("RTDE watchdog", move_result="watchdog")

    def _tick_motion(self, dt: float) -> None:
        m = self.motion
        if m is None or m.done:
            return
        if self._motion_clock is not None:
            # A motion's clock starts when it was set, not at the previous tick (its planning held the lock).
            dt = min(dt, time.monotonic() - self._motion_clock)
            self._motion_clock = None
        k = self.config.speed * self.speed_slider
        q_before = self.q.copy()
        if isinstance(m, _SpeedMotion):
            self._tick_speed(m, dt, k)
        else:
            a = m.amax * k * k
            u_before = m.u
            if m.stop_decel is not None:
                m.v = max(0.0, m.v - m.stop_decel * k * k * dt)
                m.u = min(m.length, m.u + m.v * dt)
                if m.v == 0.0:
                    self.q = m.path(m.u)
                    self._end_motion("stopped")
                    return
            else:
                remaining = m.length - m.u
                v_brake = math.sqrt(2 * a * max(remaining, 0.0))
                m.v = min(m.v + a * dt, m.vmax * k, v_brake)
                if remaining <= m.v * dt or remaining <= 1e-9:
                    m.u = m.length
                else:
                    m.u += m.v * dt
            q_new = m.path(m.u)
            step = float(np.abs(q_new - self.q).max())
            limit = kin.MAX_JOINT_SPEED * k * dt
            if step > limit and m.u > u_before:
                # No joint faster than 180 deg/s (x K): slow down along the path, as near a singularity.
                f = limit / step
                m.u = u_before + (m.u - u_before) * f
                m.v *= f
                q_new = m.path(m.u)
            if not self.above_safety_plane(q_new):
                self.protective_stop(
                    f"safety plane: the tool went below z = {self.config.safety_plane_z:.3f} m"
                )
                return
            self.q = q_new
            if m.u >= m.length:
                self._end_motion("done")
        if dt > 0 and self.motion is m and not m.done:
            self.qd = (self.q - q_before) / dt
            self.tcp_speed = _twist(self.tcp_pose(q_before), self.tcp_pose(), dt)

    def _tick_speed(self, m: _SpeedMotion, dt: float, k: float) -> None:
        speed = float(np.linalg.norm(m.xd[:3])) or 1.0
        ds = m.amax * k * dt / speed
        if m.stop_decel is not None:
            m.scale = max(0.0, m.scale - ds)
            if m.scale == 0.0:
                self._end_motion("stopped")
                return
        else:
            m.scale = min(1.0, m.scale + ds)
        pose = self.tcp_pose()
        pose[:3] += m.xd[:3] * m.scale * k * dt
        q = self.ik(pose, self.q)
        if q is None:
            self.protective_stop("moveUntilContact: the tool left the reachable workspace")
            return
        if not self.above_safety_plane(q):
            self.protective_stop(f"safety plane: the tool went below z = {self.config.safety_plane_z:.3f} m")
            return
        self.q = q
        if self.object_under_tcp(0.0) is not None:
            m.contact = True
            self._end_motion("contact")


def _twist(p0: Vec, p1: Vec, dt: float) -> Vec:
    """The base-frame twist that takes pose p0 to p1 in dt seconds, (6,)."""
    rot = Rotation.from_rotvec(p1[3:]) * Rotation.from_rotvec(p0[3:]).inv()
    return np.concatenate([(p1[:3] - p0[:3]) / dt, rot.as_rotvec() / dt])
