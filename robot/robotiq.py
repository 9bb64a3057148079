"""Robotiq AirPick (or EPick) vacuum gripper over the URCap socket (port 63352 of the UR controller).

ASCII protocol: `SET VAR value [VAR value ...]\\n` is answered `ack` (no newline), `GET VAR\\n` is answered
`VAR value\\n`. Activate: `SET ACT 1`, wait for `STA 3`. Grip: `SET MOD 0 POS 22 GTO 1`, then `OBJ` 1 or 2
means held. Release: `SET POS 255 GTO 1`, then `OBJ 3`. `OBJ` turning 3 while a part was held and no release
was asked for means the part was lost (`GripperState.object == "lost"`, sticky until the next grip or
release).

Every socket operation has a timeout (`timeout_s`); a broken or silent socket raises `DeviceError` and
the next call reconnects. Thread-safe: one lock serialises the request/reply pairs, so the executor thread
and the dashboard's state readers may share one instance.
"""

from __future__ import annotations

import socket
import threading
import time

from robot.interfaces import DeviceError, GripperState, ObjectStatus, VacuumGripper, requires_connection

PORT = 63352
GRIP_PRESSURE_KPA = 22
"""POS request for a grip (below 100 grips)."""
RELEASE_PRESSURE = 255
"""POS request for a release (100 and above releases)."""


class RobotiqAirPick(VacuumGripper):
    """The AirPick through the URCap socket at `host`:63352."""

    def __init__(
        self, host: str, port: int = PORT, timeout_s: float = 1.0, activate_timeout_s: float = 5.0
    ) -> None:
        self.host = host
        self.port = port
        self.timeout_s = timeout_s
        self.activate_timeout_s = activate_timeout_s
        self._sock: socket.socket | None = None
        self._lock = threading.Lock()
        self._connected = False
        self._holding = False
        self._lost = False
        self._vacuum_on = False

    # ------------------------------------------------------------ connection

    def connect(self) -> None:
        with self._lock:
            self._open()
        self._connected = True

    def disconnect(self) -> None:
        self._connected = False
        with self._lock:
            self._close()

    @property
    def is_connected(self) -> bool:
        return self._connected

    def _open(self) -> None:
        try:
            self._sock = socket.create_connection((self.host, self.port), timeout=self.timeout_s)
            self._sock.settimeout(self.timeout_s)
        except OSError as e:
            self._sock = None
            raise DeviceError(f"gripper socket {self.host}:{self.port}: {e}") from None

    def _close(self) -> None:
        if self._sock is not None:
            try:
                self._sock.close()
            except OSError:
                pass
            self._sock = None

    def _request(self, line: str) -> str:
        """Send one command line, return its reply (caller holds no lock).

        A kept-open socket that turns out closed (the controller restarted) is reopened and the request
        sent once more (every request here is idempotent); a timeout is not retried.
        """
        with self._lock:
            fresh = self._sock is None
            if fresh:
                self._open()
            try:
                return self._exchange(line)
            except TimeoutError:
                self._close()
                raise DeviceError(f"gripper socket {self.host}:{self.port}: {line!r}: timed out") from None
            except OSError as e:
                self._close()
                if fresh:
                    raise DeviceError(f"gripper socket {self.host}:{self.port}: {line!r}: {e}") from None
            self._open()
            try:
                return self._exchange(line)
            except OSError as e:
                self._close()
                raise DeviceError(
                    f"gripper socket {self.host}:{self.port}: {line!r}: {e or 'timed out'}"
                ) from None

    def _exchange(self, line: str) -> str:
        assert self._sock is not None
        self._sock.sendall((line + "\n").encode())
        buf = b""
        while not buf.endswith(b"\n") and buf != b"ack":
            chunk = self._sock.recv(256)
            if not chunk:
                raise ConnectionResetError("connection closed")
            buf += chunk
        return buf.decode(errors="replace").strip()

    def _set(self, **values: int) -> None:
        reply = self._request("SET " + " ".join(f"{k} {v}" for k, v in values.items()))
        if reply != "ack":
            raise DeviceError(f"gripper refused SET {values}: {reply!r}")

    def _get(self, var: str) -> int:
        reply = self._request(f"GET {var}")
        parts = reply.split()
        if len(parts) != 2 or parts[0] != var:
            raise DeviceError(f"gripper: unexpected reply to GET {var}: {reply!r}")
        try:
            return int(float(parts[1]))
        except ValueError:
            raise DeviceError(f"gripper: unexpected reply to GET {var}: {reply!r}") from None

    # ------------------------------------------------------------ VacuumGripper

    @requires_connection
    def state(self) -> GripperState:
        sta, obj, pos, flt = self._get("STA"), self._get("OBJ"), self._get("POS"), self._get("FLT")
        status: ObjectStatus
        if obj in (1, 2):
            status = "held"
            if self._vacuum_on:
                self._holding = True
        elif obj == 0:
            status = "regulating"
        else:
            if self._holding and self._vacuum_on:
                self._lost = True
                self._holding = False
            status = "lost" if self._lost else "none"
        return GripperState(
            active=sta == 3,
            vacuum_on=self._vacuum_on,
            object=status,
            pressure_kpa=float(pos),
            fault=flt,
            extra={"OBJ": obj, "STA": sta},
        )

    @requires_connection
    def activate(self) -> None:
        """ACT 1 and wait for STA 3 (a 0 to 1 edge clears faults)."""
        if self._get("STA") == 3 and self._get("ACT") == 1:
            return
        self._set(ACT=0)
        self._set(ACT=1)
        end = time.monotonic() + self.activate_timeout_s
        while time.monotonic() < end:
            if self._get("STA") == 3:
                return
            time.sleep(0.02)
        raise DeviceError(f"gripper did not activate (STA 3) within {self.activate_timeout_s} s")

    @requires_connection
    def grip(self) -> None:
        self._lost = False
        self._holding = False
        self._vacuum_on = True
        self._set(MOD=0, POS=GRIP_PRESSURE_KPA, GTO=1)

    @requires_connection
    def release(self) -> None:
        self._vacuum_on = False
        self._holding = False
        self._lost = False
        self._set(POS=RELEASE_PRESSURE, GTO=1)
