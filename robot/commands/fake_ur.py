"""`seg2grasp fake-ur`: serve a protocol-level UR5e controller emulator for the real ur_rtde client.

Examples:

    seg2grasp fake-ur --host 127.0.0.2
    seg2grasp fake-ur --host 127.0.0.3 --speed 5 --object=0.45,-0.10,0.05,0.02 --object=-0.40,0.20,0.03
    seg2grasp fake-ur --host 127.0.0.2 --send moves            # ask a running emulator (control channel)
    seg2grasp fake-ur --host 127.0.0.2 --send protective-stop

Serving, it prints one line when every port listens (`fake-ur ready on HOST ...`) and runs until
interrupted. With `--send LINE` it serves nothing: it sends one control-channel command to the emulator on
`--host` and prints the reply (exit status 2 on an `error` reply or when nothing answers).
"""

from __future__ import annotations

import argparse
import ipaddress
import math
import signal
import socket
import sys
import threading

from core.errors import UserError


def _object(text: str) -> tuple[float, float, float, float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) not in (3, 4) or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"expected x,y,z[,radius] in metres, got {text!r}")
    if len(values) == 3:
        values.append(0.02)
    if values[3] <= 0:
        raise argparse.ArgumentTypeError(f"the radius must be positive, got {values[3]:g}")
    return values[0], values[1], values[2], values[3]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = "Examples:\n\n" + __doc__.split("Examples:\n\n", 1)[1] + "\nSee docs/fake-ur.md."
    parser.add_argument(
        "--host", default="127.0.0.2", help="loopback address to serve on (default 127.0.0.2)"
    )
    parser.add_argument("--speed", type=float, default=1.0, help="time factor K: motions run K times faster")
    parser.add_argument("--control-port", type=int, default=29998, help="fault-injection channel port")
    parser.add_argument(
        "--object",
        type=_object,
        action="append",
        default=[],
        metavar="X,Y,Z[,R]",
        help="a part the cup can grip: top-surface centre in the robot base frame and radius (m); repeatable",
    )
    parser.add_argument(
        "--safety-plane-z",
        type=float,
        default=-0.05,
        help="base-frame z below which the tool protective-stops",
    )
    parser.add_argument(
        "--powered-off", action="store_true", help="start powered off (dashboard: power on, brake release)"
    )
    parser.add_argument(
        "--send", metavar="LINE", help="send one control-channel command to a running emulator"
    )
    parser.add_argument(
        "--grip-tolerance", type=float, default=0.005, help="cup-to-surface distance for a grip (m)"
    )


def _send(host: str, port: int, line: str) -> int:
    try:
        with socket.create_connection((host, port), timeout=5.0) as s:
            s.sendall(line.strip().encode() + b"\n")
            reply = s.makefile("rb").readline().decode().strip()
    except OSError as e:
        raise UserError(f"no fake-ur control channel at {host}:{port}: {e.strerror or e}") from e
    if not reply.startswith("ok"):
        raise UserError(f"fake-ur answered: {reply or '(nothing)'}")
    print(reply)
    return 0


def run(args: argparse.Namespace) -> int:
    from robot.fake_ur import FakeUR, FakeURConfig

    try:
        if not ipaddress.ip_address(args.host).is_loopback:
            raise UserError(f"--host must be a loopback address (127.x.y.z), got {args.host}")
    except ValueError as e:
        raise UserError(f"--host is not an IP address: {args.host}") from e
    if not (math.isfinite(args.speed) and args.speed > 0):
        raise UserError(f"--speed must be positive, got {args.speed}")
    if not (math.isfinite(args.grip_tolerance) and args.grip_tolerance > 0):
        raise UserError(f"--grip-tolerance must be positive, got {args.grip_tolerance}")
    if not math.isfinite(args.safety_plane_z):
        raise UserError(f"--safety-plane-z must be a finite height, got {args.safety_plane_z}")
    if not 1 <= args.control_port <= 65535:
        raise UserError(f"--control-port must be a TCP port, got {args.control_port}")
    if args.send is not None:
        return _send(args.host, args.control_port, args.send)
    config = FakeURConfig(
        host=args.host,
        speed=args.speed,
        control_port=args.control_port,
        objects=list(args.object),
        safety_plane_z=args.safety_plane_z,
        grip_tolerance_m=args.grip_tolerance,
        powered_off=args.powered_off,
    )
    ur = FakeUR(config)
    try:
        ur.start()
    except OSError as e:
        raise UserError(str(e)) from e
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    print(
        f"fake-ur ready on {args.host} (dashboard 29999, script 30001-30003, rtde 30004, robotiq 63352, "
        f"control {args.control_port}; speed x{args.speed:g})",
        flush=True,
    )
    try:
        while not done.wait(0.5):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        ur.close()
    sys.stdout.flush()
    return 0
