"""`seg2grasp replay DIR`: serve a recording in the dashboard as if it were the camera.

    seg2grasp replay recordings/20261214-101500
    seg2grasp replay recordings/20261214-101500 --config cell.toml --port 8090

The arm and gripper are the ones the configuration names (the simulated cell by default); the frames
come from the recording, one per capture (Record tab: step forward and back).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from app.commands import serve
from app.recording import frame_dirs
from core.errors import UserError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dir", help="recording directory")
    serve.add_arguments(parser)


def run(args: argparse.Namespace) -> int:
    d = Path(args.dir)
    if not d.is_dir():
        raise UserError(f"recording not found: {d}")
    if not frame_dirs(d):
        raise UserError(f"{d}: the recording holds no frames")
    return serve.run(args, replay=str(d))
