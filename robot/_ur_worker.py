"""The ur_rtde worker process of `robot.ur5e.UR5eArm` (a child process, never the application's).

Started as `python -m robot._ur_worker FD HOST HEARTBEAT_S WATCHDOG_HZ`, where FD is the child's end of a
socket pair that carries `multiprocessing.connection.Connection` messages.

Every ur_rtde object lives here: the constructors can block forever while holding the GIL, which would
freeze the whole application; in this process the supervisor just kills us. Messages over the pipe
(pickled tuples):

- to the supervisor: `("ready", info)` once both interfaces are constructed; `("hb", snapshot)` every
  `heartbeat_s` from the heartbeat thread (the RTDE state, the async progress and `time.monotonic()`);
  `("reply", req_id, ok, value)` for each request.
- from the supervisor: `(req_id, method, args)`; methods are the `_Handler` methods.

Threads: the main thread serves requests; the heartbeat thread reads the state and kicks the robot-side
watchdog once it is armed (the first move arms it). Both use the control interface under one lock, so
its commands never interleave on the wire. Imports stay light so the worker starts fast.
"""

from __future__ import annotations

import threading
import time
from multiprocessing.connection import Connection
from typing import Any


class _Handler:
    """Requests the supervisor can make; each runs on the worker's main thread."""

    def __init__(self, host: str, watchdog_hz: float) -> None:
        import rtde_control
        import rtde_receive

        self.r = rtde_receive.RTDEReceiveInterface(host)
        self.c = rtde_control.RTDEControlInterface(host)
        self.lock = threading.Lock()
        self.watchdog_hz = watchdog_hz
        self.watchdog_armed = False
        self._control_fields: dict[str, Any] = {
            "async_running": False,
            "op_id": 0,
            "program_running": bool(self.c.isProgramRunning()),
            "control_connected": bool(self.c.isConnected()),
        }

    def _arm_watchdog(self) -> None:
        if not self.watchdog_armed and self.watchdog_hz > 0:
            if not self.c.setWatchdog(self.watchdog_hz):
                raise RuntimeError("setWatchdog refused")
            self.watchdog_armed = True

    def move_j(self, q: list[float], speed: float, acceleration: float) -> bool:
        with self.lock:
            self._arm_watchdog()
            return bool(self.c.moveJ(q, speed, acceleration, True))

    def move_l(self, pose: list[float], speed: float, acceleration: float) -> bool:
        with self.lock:
            self._arm_watchdog()
            return bool(self.c.moveL(pose, speed, acceleration, True))

    def stop(self, linear: bool) -> bool:
        with self.lock:
            if linear:
                self.c.stopL(10.0, True)
            else:
                self.c.stopJ(4.0, True)
        return True

    def ik(self, pose: list[float], q_near: list[float]) -> list[float] | None:
        with self.lock:
            if not self.c.getInverseKinematicsHasSolution(pose, q_near):
                return None
            return list(self.c.getInverseKinematics(pose, q_near))

    def pose_safe(self, pose: list[float]) -> bool:
        with self.lock:
            return bool(self.c.isPoseWithinSafetyLimits(pose))

    def set_tcp(self, offset: list[float]) -> bool:
        with self.lock:
            return bool(self.c.setTcp(offset))

    def set_payload(self, mass: float, cog: list[float]) -> bool:
        with self.lock:
            return bool(self.c.setPayload(mass, cog))

    def reupload(self) -> bool:
        with self.lock:
            self.watchdog_armed = False
            return bool(self.c.reuploadScript())

    def snapshot(self) -> dict[str, Any]:
        """The state for one heartbeat. Never waits for the control lock: while a command holds it, the
        control-side fields repeat their last values (and the watchdog kick waits for the next beat)."""
        t = time.monotonic()  # stamped before reading: a move acknowledged later is never reported as seen
        if self.lock.acquire(blocking=False):
            try:
                if self.watchdog_armed:
                    self.c.kickWatchdog()
                progress = self.c.getAsyncOperationProgressEx()
                self._control_fields = {
                    "async_running": bool(progress.isAsyncOperationRunning()),
                    "op_id": int(progress.operationId()),
                    "program_running": bool(self.c.isProgramRunning()),
                    "control_connected": bool(self.c.isConnected()),
                }
            finally:
                self.lock.release()
        r = self.r
        c = self._control_fields
        return {
            "q": list(r.getActualQ()),
            "tcp": list(r.getActualTCPPose()),
            "robot_mode": int(r.getRobotMode()),
            "safety_mode": int(r.getSafetyMode()),
            "protective_stop": bool(r.isProtectiveStopped()),
            "emergency_stop": bool(r.isEmergencyStopped()),
            "timestamp": float(r.getTimestamp()),
            "connected": bool(r.isConnected()) and c["control_connected"],
            "program_running": c["program_running"],
            "async_running": c["async_running"],
            "op_id": c["op_id"],
            "t": t,
        }


def main(conn: Connection, host: str, heartbeat_s: float, watchdog_hz: float) -> None:
    """Entry point of the worker process."""
    send_lock = threading.Lock()

    def send(msg: tuple) -> None:
        with send_lock:
            conn.send(msg)

    try:
        h = _Handler(host, watchdog_hz)
    except Exception as e:  # the supervisor reports it as the link's last error
        send(("fatal", f"{type(e).__name__}: {e}"))
        return
    send(("ready", {"host": host}))

    def heartbeat() -> None:
        while True:
            try:
                send(("hb", h.snapshot()))
            except (OSError, EOFError, BrokenPipeError):
                return
            except Exception as e:  # a failing getter: tell the supervisor, which restarts us
                send(("fatal", f"{type(e).__name__}: {e}"))
                return
            time.sleep(heartbeat_s)

    threading.Thread(target=heartbeat, name="ur-heartbeat", daemon=True).start()
    while True:
        try:
            req_id, method, args = conn.recv()
        except (EOFError, OSError):
            return
        try:
            value = getattr(h, method)(*args)
            send(("reply", req_id, True, value))
        except Exception as e:
            send(("reply", req_id, False, f"{type(e).__name__}: {e}"))


if __name__ == "__main__":
    import sys

    fd, host_arg, hb_arg, wd_arg = sys.argv[1:5]
    main(Connection(int(fd)), host_arg, float(hb_arg), float(wd_arg))
