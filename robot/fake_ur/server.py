"""The emulator's TCP services on one loopback address, and the `FakeUR` object that owns them.

Ports: 29999 dashboard, 30001-30003 script (30003 is where ur_rtde uploads `rtde_control`), 30004 RTDE,
63352 the Robotiq URCap socket, and the control channel (default 29998, see `docs/fake-ur.md`).

Threads: one accept thread per port, one thread per accepted connection (RTDE connections have a second,
writer thread for the data stream), the controller's tick thread and the control-script interpreter. All
state lives in the `Controller` behind its lock; this module only speaks the protocols. Run it in its own
process: the ur_rtde constructors hold the GIL while they wait for replies, so an emulator in the client's
process deadlocks.
"""

from __future__ import annotations

import json
import math
import socket
import struct
import threading
import time
from collections.abc import Callable
from typing import Any

from robot.fake_ur import rtde
from robot.fake_ur.control_script import SCRIPT_COMMANDS, ControlScript, is_rtde_control, script_command_ids
from robot.fake_ur.controller import ROBOT_MODE_RUNNING, SAFETY_NORMAL, Controller, FakeURConfig

DASHBOARD_PORT = 29999
SCRIPT_PORTS = (30001, 30002, 30003)
RTDE_PORT = 30004
ROBOTIQ_PORT = 63352

URCONTROL_VERSION = (5, 11, 1, 108318)
POLYSCOPE_VERSION = "URSoftware 5.11.1.108318 (Dec 07 2021)"
_ROBOT_MODES = {3: "POWER_OFF", 4: "POWER_ON", 5: "IDLE", 7: "RUNNING"}
_SAFETY = {1: "NORMAL", 3: "PROTECTIVE_STOP", 7: "ROBOT_EMERGENCY_STOP"}


class FakeUR:
    """A UR5e controller emulator serving the real ur_rtde client on `config.host`.

    `start()` binds every port (an `OSError` names the one in use) and returns; `close()` stops everything.
    Methods may be called from any thread.
    """

    def __init__(self, config: FakeURConfig) -> None:
        self.config = config
        self.ctl = Controller(config)
        self._listeners: dict[int, socket.socket] = {}
        self._services: list[tuple[int, Callable[[socket.socket], None]]] = []
        self._conns: set[socket.socket] = set()
        self._conns_lock = threading.Lock()
        self.input_owners: dict[str, _RTDEConnection] = {}
        """Which RTDE connection owns each input field (a second owner gets IN_USE)."""
        self._closed = threading.Event()
        self.script: ControlScript | None = None
        self.last_upload: str = ""

    # ----- lifecycle ------------------------------------------------------------------------------
    def start(self) -> None:
        self._services = [
            (DASHBOARD_PORT, self._dashboard),
            *[(p, self._script_port) for p in SCRIPT_PORTS],
            (RTDE_PORT, lambda s: _RTDEConnection(self, s).serve()),
            (ROBOTIQ_PORT, self._robotiq),
            (self.config.control_port, self._control),
        ]
        for port, handler in self._services:
            self._listen(port, handler)
        threading.Thread(target=self.ctl.run_ticks, daemon=True, name="controller-tick").start()

    def _listen(self, port: int, handler: Callable[[socket.socket], None]) -> None:
        srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            srv.bind((self.config.host, port))
        except OSError as e:
            srv.close()
            self.close()
            raise OSError(f"cannot listen on {self.config.host}:{port}: {e.strerror}") from e
        srv.listen(16)
        self._listeners[port] = srv
        threading.Thread(
            target=self._accept_loop, args=(srv, handler, port), daemon=True, name=f"accept-{port}"
        ).start()

    def _unlisten(self, port: int) -> None:
        srv = self._listeners.pop(port)
        try:
            srv.shutdown(socket.SHUT_RDWR)  # wakes the accept thread
        except OSError:
            pass
        srv.close()

    def set_offline(self, offline: bool) -> None:
        """Offline: every port but the control channel stops listening and every connection closes, so a
        client sees `connection refused`, as with a controller that is switched off; online listens again
        (the arm's state is kept)."""
        for port, handler in self._services:
            if port == self.config.control_port:
                continue
            if offline and port in self._listeners:
                self._unlisten(port)
            elif not offline and port not in self._listeners:
                self._listen(port, handler)
        if offline:
            self.drop_connections()

    def close(self) -> None:
        self._closed.set()
        self.ctl.shutdown()
        for port in list(self._listeners):
            self._unlisten(port)
        self.drop_connections()

    def drop_connections(self) -> int:
        """Close every client connection (not the control channel's); returns how many."""
        with self._conns_lock:
            conns = list(self._conns)
            self._conns.clear()
        for c in conns:
            try:
                c.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            c.close()
        return len(conns)

    def _accept_loop(self, srv: socket.socket, handler: Callable[[socket.socket], None], port: int) -> None:
        while not self._closed.is_set():
            try:
                conn, _ = srv.accept()
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            if port != self.config.control_port:
                with self._conns_lock:
                    self._conns.add(conn)
                if self.ctl.hang:
                    continue  # accepted, never answered (until `drop`)
            threading.Thread(
                target=self._serve, args=(conn, handler), daemon=True, name=f"conn-{port}"
            ).start()

    def _serve(self, conn: socket.socket, handler: Callable[[socket.socket], None]) -> None:
        try:
            handler(conn)
        except (OSError, ConnectionError, struct.error):
            pass
        finally:
            with self._conns_lock:
                self._conns.discard(conn)
            conn.close()

    def wait_while_hung(self) -> None:
        while self.ctl.hang and not self._closed.is_set():
            time.sleep(0.02)

    # ----- line-based services --------------------------------------------------------------------
    def _lines(self, conn: socket.socket, honour_hang: bool = True) -> Any:
        """The stripped text lines a client sends, until it hangs up; while the emulator is told to hang,
        lines wait (except on the control channel, which must stay able to clear the hang)."""
        buf = b""
        while True:
            data = conn.recv(4096)
            if not data:
                return
            buf += data
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                if honour_hang:
                    self.wait_while_hung()
                yield line.decode(errors="replace").strip()

    def _dashboard(self, conn: socket.socket) -> None:
        conn.sendall(b"Connected: Universal Robots Dashboard Server\n")
        for line in self._lines(conn):
            reply = self.dashboard_reply(line)
            conn.sendall(reply.encode() + b"\n")
            if line == "quit":
                return

    def dashboard_reply(self, line: str) -> str:
        """One dashboard command's reply line (`could not understand` for unknown commands)."""
        ctl = self.ctl
        cmd = line.strip()
        low = cmd.lower()
        with ctl.lock:
            if low == "polyscopeversion":
                return POLYSCOPE_VERSION
            if low == "version":
                return POLYSCOPE_VERSION.split(" (")[0]
            if low == "get serial number":
                return self.config.serial_number
            if low == "get robot model":
                return "UR5"
            if low == "is in remote control":
                return "true"
            if low == "robotmode":
                return f"Robotmode: {_ROBOT_MODES.get(ctl.robot_mode, 'IDLE')}"
            if low in ("safetystatus", "safetymode"):
                name = "Safetystatus" if low == "safetystatus" else "Safetymode"
                return f"{name}: {_SAFETY.get(ctl.safety_mode, 'NORMAL')}"
            if low == "running":
                return f"Program running: {'true' if ctl.program_running else 'false'}"
            if low == "programstate":
                return f"{'PLAYING' if ctl.program_running else 'STOPPED'} {ctl.program_name}"
            if low == "power on":
                ctl.power_on()
                return "Powering on"
            if low == "power off":
                ctl.power_off()
                return "Powering off"
            if low == "brake release":
                ctl.brake_release()
                return "Brake releasing"
            if low == "unlock protective stop":
                return ctl.unlock_protective_stop()
            if low == "close safety popup":
                return "closing safety popup"
            if low == "close popup":
                return "closing popup"
            if low.startswith("popup"):
                return "showing popup"
            if low.startswith("addtolog"):
                ctl.log(f"dashboard log: {cmd[8:].strip()}")
                return "Added log message"
            if low == "stop":
                # "Stopped" with or without a running program: ur_rtde's reuploadScript() stops the script
                # first and then sends `stop`, and raises on any other reply.
                ctl.stop_program("dashboard stop")
                return "Stopped"
            if low == "pause":
                return "Failed to execute: pause"
            if low == "play":
                return "Failed to execute: play"
            if low == "get loaded program":
                return "No program loaded"
            if low.startswith("load "):
                return f"File not found: {cmd[5:].strip()}"
            if low == "isprogramsaved":
                return f"true {ctl.program_name}"
            if low == "restart safety":
                ctl.safety_mode = SAFETY_NORMAL
                ctl.power_off()
                return "Restarting safety"
            if low == "quit":
                return "Disconnected"
            if low == "shutdown":
                return "Shutting down"
        return f"could not understand: '{cmd}'"

    def _script_port(self, conn: socket.socket) -> None:
        conn.settimeout(0.05)
        buf = b""
        while not self._closed.is_set():
            try:
                data = conn.recv(65536)
            except TimeoutError:
                data = None
            if data:
                buf += data
                continue
            if buf:
                self.wait_while_hung()
                self.program_uploaded(buf.decode(errors="replace"))
                buf = b""
            if data == b"":
                return

    def program_uploaded(self, text: str) -> None:
        """A URScript program arrived on a script port."""
        ctl = self.ctl
        self.last_upload = text
        if is_rtde_control(text):
            ctl.log(f"rtde_control uploaded ({len(text)} bytes)")
            self.script = ControlScript(ctl, text)
            self.script.start()
            return
        first = text.strip().splitlines()[0] if text.strip() else ""
        if first.startswith("def "):
            ctl.stop_program("a new program was sent")
        ctl.log(f"program not emulated, ignored: {first[:80]!r}")

    def _robotiq(self, conn: socket.socket) -> None:
        grip = self.ctl.gripper
        for line in self._lines(conn):
            parts = line.split()
            if not parts:
                continue
            with self.ctl.lock:
                if parts[0] == "SET" and len(parts) >= 3 and len(parts) % 2 == 1:
                    try:
                        for var, value in zip(parts[1::2], parts[2::2], strict=True):
                            grip.set(var, int(value))
                        reply = b"ack"
                    except (KeyError, ValueError):
                        reply = b"?"
                elif parts[0] == "GET" and len(parts) == 2 and grip.get(parts[1]) >= 0:
                    reply = f"{parts[1]} {grip.get(parts[1])}\n".encode()
                else:
                    reply = b"?"
            conn.sendall(reply)

    # ----- the control channel --------------------------------------------------------------------
    def _control(self, conn: socket.socket) -> None:
        for line in self._lines(conn, honour_hang=False):
            conn.sendall(self.control(line).encode() + b"\n")

    def control(self, line: str) -> str:
        """One control-channel command; the reply is one line, `ok ...` or `error ...`."""
        ctl = self.ctl
        words = line.split()
        if not words:
            return "error empty command"
        cmd, args = words[0].lower(), words[1:]
        try:
            with ctl.lock:
                if cmd == "ping":
                    return "ok pong"
                if cmd == "state":
                    return "ok " + json.dumps(self.state())
                if cmd == "moves":
                    return "ok " + json.dumps([m.to_json() for m in ctl.moves])
                if cmd == "events":
                    return "ok " + json.dumps(ctl.events)
                if cmd == "script":
                    ids = script_command_ids(self.last_upload)
                    info = {
                        "length": len(self.last_upload),
                        "command_ids": sorted(ids),
                        "unknown_to_emulator": sorted(ids - set(SCRIPT_COMMANDS)),
                        "absent_from_script": sorted(set(SCRIPT_COMMANDS) - ids) if ids else [],
                    }
                    return "ok " + json.dumps(info)
                if cmd == "hang":
                    ctl.hang = True
                    ctl.log("fault: hang (connections accepted, never answered)")
                    return "ok hanging"
                if cmd == "protective-stop":
                    ctl.protective_stop("fault injection: " + (" ".join(args) or "control channel"))
                    return "ok protective stop"
                if cmd == "estop":
                    ctl.emergency_stop("fault injection")
                    return "ok emergency stop"
                if cmd == "lose-part":
                    return "ok part lost" if ctl.gripper.lose_part() else "error no part is held"
                if cmd == "clear":
                    ctl.hang = False
                    if ctl.release_emergency_stop():
                        ctl.robot_mode = ROBOT_MODE_RUNNING
                    ctl.log("fault injection cleared")
                    return "ok cleared"
                if cmd == "object":
                    x, y, z = (float(a) for a in args[:3])
                    r = float(args[3]) if len(args) > 3 else 0.02
                    if not all(math.isfinite(v) for v in (x, y, z, r)) or r <= 0 or len(args) > 4:
                        raise ValueError
                    return f"ok {ctl.add_object(x, y, z, r)}"
                if cmd == "objects":
                    return "ok " + json.dumps(ctl.objects)
                if cmd == "clear-objects":
                    ctl.clear_objects()
                    return "ok"
                if cmd == "speed":
                    k = float(args[0])
                    if not (math.isfinite(k) and k > 0):
                        raise ValueError
                    self.config.speed = k
                    return f"ok speed {k:g}"
            if cmd == "drop":
                return f"ok dropped {self.drop_connections()}"
            if cmd in ("offline", "online"):
                self.set_offline(cmd == "offline")
                ctl.log(f"fault injection: {cmd}")
                return f"ok {cmd}"
        except (ValueError, IndexError):
            return f"error bad arguments for {cmd}: {' '.join(args)!r}"
        return f"error unknown command {cmd!r} (see docs/fake-ur.md)"

    def state(self) -> dict[str, Any]:
        ctl = self.ctl
        with ctl.lock:
            g = ctl.gripper
            return {
                "time": ctl.now(),
                "q": ctl.q.tolist(),
                "tcp_pose": ctl.tcp_pose().tolist(),
                "tcp_offset": ctl.tcp_offset.tolist(),
                "payload": ctl.payload_mass,
                "robot_mode": ctl.robot_mode,
                "safety_mode": ctl.safety_mode,
                "program_running": ctl.program_running,
                "moving": ctl.motion_active(),
                "digital_out": ctl.digital_out,
                "watchdog_period": ctl.watchdog_period,
                "hang": ctl.hang,
                "speed": self.config.speed,
                "gripper": {"ACT": g.act, "STA": g.sta, "OBJ": g.obj, "POS": g.get("POS"), "GTO": g.gto},
                "held_object": None if g.held is None else g.held["id"],
            }


class _RTDEConnection:
    """One RTDE client: its recipes, its claimed input fields and its data stream."""

    def __init__(self, ur: FakeUR, sock: socket.socket) -> None:
        self.ur = ur
        self.sock = sock
        self.send_lock = threading.Lock()
        self.outputs: dict[int, tuple[list[str], list[str], struct.Struct, float]] = {}
        self.inputs: dict[int, tuple[list[str], list[str], struct.Struct]] = {}
        self.next_input_id = 1
        self.started = False
        self.open = True

    def send(self, msg_type: int, payload: bytes = b"") -> None:
        with self.send_lock:
            self.sock.sendall(rtde.pack_message(msg_type, payload))

    def _recv_exact(self, n: int) -> bytes:
        buf = b""
        while len(buf) < n:
            data = self.sock.recv(n - len(buf))
            if not data:
                raise ConnectionError("closed")
            buf += data
        return buf

    def serve(self) -> None:
        try:
            while True:
                size, msg_type = struct.unpack(">HB", self._recv_exact(3))
                payload = self._recv_exact(size - 3) if size > 3 else b""
                self.ur.wait_while_hung()
                self.handle(msg_type, payload)
        finally:
            self.open = False
            with self.ur.ctl.lock:
                for name in [n for n, c in self.ur.input_owners.items() if c is self]:
                    del self.ur.input_owners[name]

    def handle(self, msg_type: int, payload: bytes) -> None:
        ctl = self.ur.ctl
        if msg_type == rtde.REQUEST_PROTOCOL_VERSION:
            (version,) = struct.unpack(">H", payload[:2])
            self.send(msg_type, struct.pack(">B", int(version in (1, 2))))
        elif msg_type == rtde.GET_URCONTROL_VERSION:
            self.send(msg_type, struct.pack(">IIII", *URCONTROL_VERSION))
        elif msg_type == rtde.CONTROL_PACKAGE_SETUP_OUTPUTS:
            (freq,) = struct.unpack(">d", payload[:8])
            names = [n for n in payload[8:].decode().split(",") if n]
            types = [rtde.output_type(n) or "NOT_FOUND" for n in names]
            ctl.log(f"RTDE: output recipe of {len(names)} fields at {freq:g} Hz")
            if "NOT_FOUND" in types:
                self.send(msg_type, struct.pack(">B", 0) + ",".join(types).encode())
                missing = [n for n, t in zip(names, types, strict=True) if t == "NOT_FOUND"]
                ctl.log(f"RTDE: output fields not found: {missing}")
                return
            rid = len(self.outputs) + 1
            freq = min(freq if freq > 0 else 125.0, self.ur.config.max_frequency)
            self.outputs[rid] = (names, types, rtde.recipe_format(types), freq)
            self.send(msg_type, struct.pack(">B", rid) + ",".join(types).encode())
        elif msg_type == rtde.CONTROL_PACKAGE_SETUP_INPUTS:
            names = [n for n in payload.decode().split(",") if n]
            with ctl.lock:
                types = []
                for n in names:
                    owner = self.ur.input_owners.get(n)
                    t = rtde.input_type(n)
                    types.append("NOT_FOUND" if t is None else "IN_USE" if owner not in (None, self) else t)
                ok = all(t not in ("NOT_FOUND", "IN_USE") for t in types)
                if ok:
                    for n in names:
                        self.ur.input_owners[n] = self
            if not ok:
                self.send(msg_type, struct.pack(">B", 0) + ",".join(types).encode())
                ctl.log(f"RTDE: input recipe refused: {dict(zip(names, types, strict=True))}")
                return
            rid = self.next_input_id
            self.next_input_id += 1
            self.inputs[rid] = (names, types, rtde.recipe_format(types))
            self.send(msg_type, struct.pack(">B", rid) + ",".join(types).encode())
        elif msg_type == rtde.CONTROL_PACKAGE_START:
            self.send(msg_type, struct.pack(">B", 1))
            if not self.started and self.outputs:
                self.started = True
                threading.Thread(target=self._stream, daemon=True, name="rtde-stream").start()
            self.started = True
        elif msg_type == rtde.CONTROL_PACKAGE_PAUSE:
            self.started = False
            self.send(msg_type, struct.pack(">B", 1))
        elif msg_type == rtde.DATA_PACKAGE:
            rid = payload[0]
            if rid not in self.inputs:
                ctl.log(f"RTDE: data package for unknown input recipe {rid}")
                return
            names, types, fmt = self.inputs[rid]
            values = rtde.group(types, fmt.unpack(payload[1 : 1 + fmt.size]))
            ctl.write_inputs(dict(zip(names, values, strict=True)))
        elif msg_type == rtde.TEXT_MESSAGE:
            ctl.log(f"RTDE text message from client: {payload!r}")

    def _stream(self) -> None:
        """Send every output recipe at its frequency while started (own thread)."""
        ctl = self.ur.ctl
        due = {rid: time.monotonic() for rid in self.outputs}
        try:
            while self.open and self.started:
                now = time.monotonic()
                for rid, (names, types, fmt, freq) in list(self.outputs.items()):
                    if now < due.get(rid, now):
                        continue
                    due[rid] = max(due.get(rid, now) + 1.0 / freq, now)
                    if ctl.hang:
                        continue
                    snap = ctl.output_values()
                    values = [_field_value(snap, n, t) for n, t in zip(names, types, strict=True)]
                    body = struct.pack(">B", rid) + fmt.pack(*rtde.flatten(types, values))
                    self.send(rtde.DATA_PACKAGE, body)
                time.sleep(max(0.0, min(due.values()) - time.monotonic()))
        except OSError:
            self.open = False


def _field_value(snap: dict[str, Any], name: str, t: str) -> Any:
    if name in snap:
        return snap[name]
    for prefix, key in (
        ("output_int_register_", "_out_int"),
        ("output_double_register_", "_out_double"),
        ("input_int_register_", "_in_int"),
        ("input_double_register_", "_in_double"),
    ):
        if name.startswith(prefix):
            return snap[key][int(name[len(prefix) :])]
    if t.startswith("VECTOR"):
        return [0] * (3 if t == "VECTOR3D" else 6)
    return False if t == "BOOL" else 0.0 if t == "DOUBLE" else 0
