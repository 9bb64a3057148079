"""Start the UR controller emulator (`seg2grasp fake-ur`) as a subprocess (tests, benchmarks, dry runs).

Use the `fake_ur` fixture from `tests/conftest.py`, or this module directly:

    from robot.fake_ur.process import FakeURProcess, start_fake_ur

    with start_fake_ur(speed=10.0, objects=[(0.45, -0.1, 0.05, 0.02)]) as ur:
        rtde_receive.RTDEReceiveInterface(ur.host)
        ur.control("protective-stop")            # -> "ok protective stop"
        ur.query("moves")                        # -> list of dicts (seq, type, target, started, result...)

`start_fake_ur(host=None, speed=1.0, objects=(), extra_args=(), timeout_s=10.0) -> FakeURProcess`
(a context manager). Each instance gets its own loopback address 127.0.0.N (ur_rtde fixes the ports), picked
from a range at random and retried when busy, so parallel tests (and parallel test runs by other people on
the machine) do not collide. `FakeURProcess` has `host`, `control_port`, `control(line) -> str` (one reply
line), `query(cmd) -> Any` (the JSON after `ok`), `restart()` (kill and start again on the same address),
`kill()` (SIGKILL, as a controller that dies) and `stop()`.
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import socket
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
"""The repository root: the emulator runs there (`python -m app.cli fake-ur`)."""
CONTROL_PORT = 29998


class FakeURProcess:
    """One `seg2grasp fake-ur` subprocess on its own loopback address."""

    def __init__(
        self,
        host: str,
        speed: float = 1.0,
        objects: Sequence[tuple[float, ...]] = (),
        extra_args: Sequence[str] = (),
        timeout_s: float = 10.0,
    ) -> None:
        self.host = host
        self.control_port = CONTROL_PORT
        self.args = [sys.executable, "-m", "app.cli", "fake-ur", "--host", host, "--speed", str(speed)]
        for obj in objects:
            self.args.append("--object=" + ",".join(str(v) for v in obj))
        self.args += list(extra_args)
        self.timeout_s = timeout_s
        self.proc: subprocess.Popen[str] | None = None

    def start(self) -> None:
        """Start the subprocess and wait for its ready line; RuntimeError with its output when it fails."""
        self.proc = subprocess.Popen(
            self.args,
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        assert self.proc.stdout is not None
        deadline = time.monotonic() + self.timeout_s
        seen: list[str] = []
        while time.monotonic() < deadline:
            line = self.proc.stdout.readline()
            if line.startswith("fake-ur ready"):
                return
            seen.append(line)
            if not line and self.proc.poll() is not None:
                break
        self.stop()
        out = "".join(seen) + self.proc.stdout.read()
        raise RuntimeError(f"fake-ur on {self.host} did not start: {out.strip()}")

    def control(self, line: str, timeout_s: float = 5.0) -> str:
        """Send one control-channel command and return its reply line."""
        with socket.create_connection((self.host, self.control_port), timeout=timeout_s) as s:
            s.sendall(line.encode() + b"\n")
            buf = b""
            while not buf.endswith(b"\n"):
                data = s.recv(1 << 20)
                if not data:
                    break
                buf += data
        return buf.decode().strip()

    def query(self, cmd: str) -> Any:
        """A control-channel query's JSON payload (`state`, `moves`, `objects`, `events`, `script`)."""
        reply = self.control(cmd)
        if not reply.startswith("ok "):
            raise RuntimeError(f"fake-ur {cmd!r}: {reply}")
        return json.loads(reply[3:])

    def kill(self) -> None:
        """SIGKILL: the controller vanishes mid-whatever, as a power loss would."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)

    def restart(self) -> None:
        """Kill the emulator and start a fresh one on the same address (its state starts over)."""
        self.kill()
        self.stop()
        deadline = time.monotonic() + 10
        while True:
            try:
                self.start()
                return
            except RuntimeError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.3)


def _free_host(rng: random.Random) -> str:
    """A 127.0.0.N on which the RTDE port can be bound right now."""
    for _ in range(50):
        host = f"127.0.0.{rng.randint(20, 250)}"
        with socket.socket() as s:
            try:
                s.bind((host, 30004))
                return host
            except OSError:
                continue
    raise RuntimeError("no free 127.0.0.N for fake-ur")


@contextlib.contextmanager
def start_fake_ur(
    host: str | None = None,
    speed: float = 1.0,
    objects: Sequence[tuple[float, ...]] = (),
    extra_args: Sequence[str] = (),
    timeout_s: float = 10.0,
) -> Iterator[FakeURProcess]:
    """Run an emulator for the duration of the `with` block (see the module docstring)."""
    rng = random.Random(os.getpid() ^ time.monotonic_ns())
    for attempt in range(5):
        ur = FakeURProcess(host or _free_host(rng), speed, objects, extra_args, timeout_s)
        try:
            ur.start()
            break
        except RuntimeError:
            if host is not None or attempt == 4:
                raise
    try:
        yield ur
    finally:
        ur.stop()
