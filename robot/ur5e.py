"""The UR5e over ur_rtde, supervised: `UR5eArm`.

Processes and threads:
- The worker process (`python -m robot._ur_worker`, a socket pair to talk over) owns every ur_rtde object. Its
  constructors can block forever while holding the GIL; they never run in the application's process.
- The supervisor thread (`ur5e-supervisor`) probes the controller with plain sockets and timeouts before
  each worker start (RTDE 30004 accepts, the dashboard server 29999 greets, the gripper socket 63352
  accepts), starts the worker, waits for its handshake, and kills and restarts it when heartbeats stop
  (`heartbeat_timeout_s`), a request goes unanswered (`call_timeout_s`), the controller's `getTimestamp()`
  stops advancing (`stale_timestamp_s`: a lost link) or the client reports a lost connection. It reports
  the link (`ArmState.link`: up, down, connecting) and the last error (`last_error`).
- The reader thread (`ur5e-reader`) receives the worker's heartbeats and replies.

Any thread may call `state()` (a cached snapshot: it never waits for the controller) and `motion_status()`;
the motion methods belong to the executor thread. Moves are asynchronous (ur_rtde `asynchronous=True`); the
executor owns the deadline. The robot-side watchdog (`setWatchdog`) is armed by the first move and kicked
by the worker's heartbeat, so the robot stops by itself when this PC, the worker or the network dies. A
protective or emergency stop is reported in the state and never unlocked here; once a person has unlocked
it (safety mode normal again) the supervisor re-uploads the control script, as ur_rtde requires.
"""

from __future__ import annotations

import itertools
import os
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from robot.interfaces import Arm, ArmState, DeviceError, Joints, MotionStatus, Pose, requires_connection

_ROOT = Path(__file__).resolve().parents[1]
Link = Literal["up", "down", "connecting"]
PROBE_PORTS = (30004, 29999, 63352)
ARRIVED_POS_M = 0.001
ARRIVED_ROT_RAD = 0.005
ARRIVED_Q_RAD = 0.002
STEADY_S = 0.25
"""A move that is not running, not at its target and whose joints rested this long has failed."""


def probe(host: str, ports: tuple[int, ...] = PROBE_PORTS, timeout_s: float = 1.0) -> str:
    """'' when the controller looks alive, else one line saying which port failed and how.

    Plain sockets with a timeout: a port must accept; the dashboard server (29999) must also send its
    greeting, which catches a controller that accepts connections but never answers.
    """
    for port in ports:
        try:
            with socket.create_connection((host, port), timeout=timeout_s) as s:
                if port == 29999:
                    s.settimeout(timeout_s)
                    greeting = s.recv(256)
                    if not greeting.startswith(b"Connected: Universal Robots Dashboard Server"):
                        return f"{host}:29999 answered {greeting[:60]!r}, not the dashboard server greeting"
        except TimeoutError:
            return f"{host}:{port} accepted but did not answer within {timeout_s} s"
        except OSError as e:
            return f"{host}:{port}: {e.strerror or e}"
    return ""


@dataclass
class _Move:
    linear: bool
    target: npt.NDArray[np.float64]
    sent_at: float
    result: MotionStatus | None = None
    last_q: npt.NDArray[np.float64] | None = None
    steady_since: float = 0.0


class UR5eArm(Arm):
    """A UR5e (or the fake-ur emulator) at `host`, driven through a supervised ur_rtde worker process."""

    def __init__(
        self,
        host: str,
        tcp_offset: Pose | None = None,
        connect_timeout_s: float = 15.0,
        heartbeat_s: float = 0.02,
        heartbeat_timeout_s: float = 0.5,
        call_timeout_s: float = 2.0,
        stale_timestamp_s: float = 0.5,
        retry_s: float = 0.5,
        watchdog_hz: float = 2.0,
        probe_ports: tuple[int, ...] = PROBE_PORTS,
    ) -> None:
        self.host = host
        self.tcp_offset = np.zeros(6) if tcp_offset is None else np.asarray(tcp_offset, float)
        self.connect_timeout_s = connect_timeout_s
        self.heartbeat_s = heartbeat_s
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.call_timeout_s = call_timeout_s
        self.stale_timestamp_s = stale_timestamp_s
        self.retry_s = retry_s
        self.watchdog_hz = watchdog_hz
        self.probe_ports = probe_ports
        self.last_error = ""
        """Why the link last went down (one line), for the dashboard."""
        self.restarts = 0
        """How many times a worker was started."""
        self.link_log: deque[tuple[float, str]] = deque(maxlen=100)
        """(time.monotonic(), why) of every link loss, newest last."""
        self._link: Link = "down"
        self._connected = False
        self._closing = threading.Event()
        self._lock = threading.Lock()
        self._send_lock = threading.Lock()
        self._proc: Any = None
        self._conn: Any = None
        self._ready = threading.Event()
        self._fatal = ""
        self._snap: dict[str, Any] | None = None
        self._last_hb = 0.0
        self._last_ts = (float("nan"), 0.0)
        self._pending: dict[int, list[Any]] = {}
        self._ids = itertools.count(1)
        self._move: _Move | None = None
        self._payload: tuple[float, tuple[float, float, float]] | None = None
        self._supervisor: threading.Thread | None = None
        self._last_reupload = 0.0

    # ------------------------------------------------------------ Device

    def connect(self) -> None:
        """Start the supervisor and wait (up to connect_timeout_s) for the link; DeviceError if it fails."""
        if self._connected:
            return
        self._closing.clear()
        self._connected = True
        self._supervisor = threading.Thread(target=self._supervise, name="ur5e-supervisor", daemon=True)
        self._supervisor.start()
        end = time.monotonic() + self.connect_timeout_s
        while time.monotonic() < end and self._link != "up":
            time.sleep(0.02)
        if self._link != "up":
            err = self.last_error or "no link"
            self.disconnect()
            raise DeviceError(f"UR5e at {self.host}: {err}")

    def disconnect(self) -> None:
        self._connected = False
        self._closing.set()
        if self._supervisor is not None and self._supervisor is not threading.current_thread():
            self._supervisor.join(timeout=5.0)
        self._supervisor = None
        self._kill("disconnected")

    @property
    def is_connected(self) -> bool:
        return self._connected

    @property
    def link(self) -> Link:
        """up, down or connecting; "connecting" also while the control script is being re-uploaded (after a
        person cleared a protective stop), when the controller cannot take commands yet."""
        link, snap = self._link, self._snap
        if link == "up" and snap is not None and not snap["program_running"]:
            healthy = snap["safety_mode"] == 1 and not snap["protective_stop"] and not snap["emergency_stop"]
            if healthy and snap["robot_mode"] == 7:
                return "connecting"
        return link

    # ------------------------------------------------------------ supervisor (its own thread)

    def _supervise(self) -> None:
        while not self._closing.is_set():
            if self._proc is None:
                self._link = "connecting"
                if not self._start_worker():
                    self._link = "down"
                    self._closing.wait(self.retry_s)
                continue
            problem = self._health()
            if problem:
                self._kill(problem)
                continue
            self._maybe_reupload()
            self._closing.wait(self.heartbeat_s)

    def _start_worker(self) -> bool:
        err = probe(self.host, self.probe_ports)
        if err:
            self.last_error = err
            return False
        ours, theirs = socket.socketpair()
        self._ready.clear()
        self._fatal = ""
        self._snap = None
        args = [str(theirs.fileno()), self.host, str(self.heartbeat_s), str(self.watchdog_hz)]
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(_ROOT), os.environ.get("PYTHONPATH", "")])}
        proc = subprocess.Popen(
            [sys.executable, "-m", "robot._ur_worker", *args],
            pass_fds=(theirs.fileno(),),
            stdin=subprocess.DEVNULL,
            env=env,
        )
        theirs.close()
        parent = Connection(ours.detach())
        with self._lock:
            self._proc, self._conn = proc, parent
        self.restarts += 1
        threading.Thread(target=self._read, args=(parent,), name="ur5e-reader", daemon=True).start()
        end = time.monotonic() + self.connect_timeout_s
        while time.monotonic() < end and not self._closing.is_set():
            if self._fatal:
                self._kill(self._fatal)
                return False
            if self._ready.is_set() and self._snap is not None:
                break
            if proc.poll() is not None:
                self._kill("the ur_rtde worker exited during the handshake")
                return False
            time.sleep(0.01)
        else:
            self._kill(f"no ur_rtde handshake within {self.connect_timeout_s} s (controller not answering)")
            return False
        try:
            self._call("set_tcp", [float(x) for x in self.tcp_offset], check_link=False)
            if self._payload is not None:
                self._call("set_payload", self._payload[0], list(self._payload[1]), check_link=False)
        except DeviceError as e:
            self._kill(str(e))
            return False
        self._last_hb = time.monotonic()
        self._last_ts = (float("nan"), time.monotonic())
        self._link = "up"
        self.last_error = ""
        return True

    def _health(self) -> str:
        """'' while the worker and the controller look alive, else why not."""
        now = time.monotonic()
        if self._fatal:
            return self._fatal
        proc = self._proc
        if proc is None or proc.poll() is not None:
            return "the ur_rtde worker died"
        if now - self._last_hb > self.heartbeat_timeout_s:
            return f"no heartbeat from the ur_rtde worker for {self.heartbeat_timeout_s} s"
        snap = self._snap
        if snap is None:
            return ""
        if not snap["connected"]:
            return "ur_rtde lost the connection to the controller"
        ts, since = self._last_ts
        if snap["timestamp"] != ts:
            self._last_ts = (snap["timestamp"], now)
        elif now - since > self.stale_timestamp_s:
            return f"controller timestamp stopped advancing for {self.stale_timestamp_s} s (lost link)"
        return ""

    def _maybe_reupload(self) -> None:
        """After a person cleared a protective stop the script is gone: upload it again (rate-limited)."""
        snap = self._snap
        if snap is None or snap["program_running"] or self._link != "up":
            return
        if snap["protective_stop"] or snap["emergency_stop"] or snap["safety_mode"] != 1:
            return
        if snap["robot_mode"] != 7 or time.monotonic() - self._last_reupload < 2.0:
            return
        self._last_reupload = time.monotonic()
        try:
            self._call("reupload", timeout_s=10.0)
        except DeviceError as e:
            self.last_error = f"re-upload of the control script failed: {e}"

    def _read(self, conn: Any) -> None:
        """Reader thread: heartbeats and replies from one worker."""
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):
                return
            kind = msg[0]
            if kind == "hb":
                self._snap = msg[1]
                self._last_hb = time.monotonic()
            elif kind == "reply":
                with self._lock:
                    slot = self._pending.get(msg[1])
                if slot is not None:
                    slot[1], slot[2] = msg[2], msg[3]
                    slot[0].set()
            elif kind == "ready":
                self._ready.set()
            elif kind == "fatal":
                self._fatal = f"ur_rtde: {msg[1]}"

    def _kill(self, reason: str) -> None:
        with self._lock:
            proc, conn = self._proc, self._conn
            self._proc = self._conn = None
            pending = list(self._pending.values())
        if proc is None:
            return
        self._link = "down"
        self.last_error = reason
        self.link_log.append((time.monotonic(), reason))
        if self._move is not None and self._move.result is None:
            self._move.result = "failed"
        for slot in pending:
            slot[1], slot[2] = False, f"link lost: {reason}"
            slot[0].set()
        proc.kill()
        try:
            proc.wait(timeout=2.0)
        except subprocess.TimeoutExpired:
            pass
        try:
            conn.close()
        except OSError:
            pass

    def _call(self, method: str, *args: Any, timeout_s: float | None = None, check_link: bool = True) -> Any:
        """Run `method` in the worker; DeviceError on refusal, lost link or timeout (which kills it)."""
        if check_link and self._link != "up":
            raise DeviceError(f"UR5e link is {self._link}: {self.last_error}")
        with self._lock:
            conn = self._conn
            if conn is None:
                raise DeviceError(f"UR5e link is down: {self.last_error}")
            req = next(self._ids)
            slot: list[Any] = [threading.Event(), False, None]
            self._pending[req] = slot
        try:
            with self._send_lock:
                conn.send((req, method, args))
            timeout = self.call_timeout_s if timeout_s is None else timeout_s
            if not slot[0].wait(timeout):
                self._kill(f"the controller did not answer {method} within {timeout} s")
                raise DeviceError(f"UR5e: {method} not answered within {timeout} s")
        except (OSError, EOFError) as e:
            raise DeviceError(f"UR5e: {method}: {e}") from None
        finally:
            with self._lock:
                self._pending.pop(req, None)
        if not slot[1]:
            raise DeviceError(f"UR5e: {method}: {slot[2]}")
        return slot[2]

    # ------------------------------------------------------------ Arm

    @requires_connection
    def state(self) -> ArmState:
        snap = self._snap
        if snap is None:
            return ArmState(q=np.zeros(6), tcp_pose=np.zeros(6), robot_mode=-1, safety_mode=0, link=self.link)
        return ArmState(
            q=np.array(snap["q"], float),
            tcp_pose=np.array(snap["tcp"], float),
            robot_mode=snap["robot_mode"],
            safety_mode=snap["safety_mode"],
            protective_stop=snap["protective_stop"],
            emergency_stop=snap["emergency_stop"],
            moving=snap["async_running"],
            timestamp=snap["timestamp"],
            link=self.link,
        )

    def _start_move(self, method: str, target: npt.NDArray[np.float64], speed: float, acc: float) -> None:
        if not self._call(method, [float(x) for x in target], float(speed), float(acc)):
            raise DeviceError(f"UR5e refused {method} (controller not ready or target invalid)")
        self._move = _Move(
            linear=method == "move_l", target=np.asarray(target, float), sent_at=time.monotonic()
        )

    @requires_connection
    def move_j(self, q: Joints, speed: float, acceleration: float) -> None:
        self._start_move("move_j", np.asarray(q, float), speed, acceleration)

    @requires_connection
    def move_l(self, pose: Pose, speed: float, acceleration: float) -> None:
        self._start_move("move_l", np.asarray(pose, float), speed, acceleration)

    @requires_connection
    def move_until_contact(self, velocity: npt.NDArray[np.float64], acceleration: float) -> None:
        """Not offered: ur_rtde 1.6.5's moveUntilContact blocks and cannot be interrupted by stopL, which
        would defeat `stop()` and starve the watchdog; the executor's final approach is a capped moveL."""
        raise DeviceError(
            "UR5e: moveUntilContact is not used (blocking in ur_rtde); use a capped-speed moveL"
        )

    def _arrived(self, m: _Move, snap: dict[str, Any]) -> bool:
        if not m.linear:
            return bool(np.abs(np.array(snap["q"]) - m.target).max() < ARRIVED_Q_RAD)
        tcp = np.array(snap["tcp"], float)
        if np.linalg.norm(tcp[:3] - m.target[:3]) > ARRIVED_POS_M:
            return False
        d = Rotation.from_rotvec(tcp[3:6]).inv() * Rotation.from_rotvec(m.target[3:6])
        return bool(d.magnitude() < ARRIVED_ROT_RAD)

    def motion_status(self) -> MotionStatus:
        """idle (no move yet), moving, done (arrived at the target) or failed (stopped short, link lost)."""
        m = self._move
        if m is None:
            return "idle"
        if m.result is not None:
            return m.result
        if self._link != "up":
            m.result = "failed"
            return "failed"
        snap = self._snap
        if snap is None or snap["t"] <= m.sent_at:
            return "moving"
        q = np.asarray(snap["q"], float)
        if m.last_q is None or np.abs(q - m.last_q).max() > 1e-6:
            m.last_q, m.steady_since = q, snap["t"]
        if snap["async_running"]:
            return "moving"
        if self._arrived(m, snap):
            m.result = "done"
            return "done"
        # Not running and not there: failed once the arm has rested STEADY_S (the progress register of
        # the controller can lag the start of a new move by a tick, so "not running" alone is not enough).
        if snap["t"] - m.steady_since > STEADY_S and snap["t"] - m.sent_at > STEADY_S:
            m.result = "failed"
            return "failed"
        return "moving"

    def stop(self) -> None:
        """stopL / stopJ now. With the link down there is nothing to send: the robot-side watchdog stops it.
        A worker that does not answer within 0.5 s is killed (which also trips the watchdog)."""
        m = self._move
        if not self._connected or self._link != "up":
            return
        try:
            self._call("stop", True if m is None else m.linear, timeout_s=0.5)
        except DeviceError:
            pass
        if m is not None and m.result is None:
            m.result = "failed"

    @requires_connection
    def inverse_kinematics(self, pose: Pose, q_near: Joints) -> Joints | None:
        q = self._call("ik", [float(x) for x in pose], [float(x) for x in q_near])
        return None if q is None else np.array(q, float)

    @requires_connection
    def is_pose_within_safety_limits(self, pose: Pose) -> bool:
        return bool(self._call("pose_safe", [float(x) for x in pose]))

    @requires_connection
    def set_tcp(self, offset: Pose) -> None:
        self.tcp_offset = np.asarray(offset, float)
        self._call("set_tcp", [float(x) for x in self.tcp_offset])

    @requires_connection
    def set_payload(self, mass_kg: float, cog: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        self._payload = (float(mass_kg), tuple(float(c) for c in cog))  # type: ignore[assignment]
        self._call("set_payload", float(mass_kg), [float(c) for c in cog])
