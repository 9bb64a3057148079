"""Arguments and cell construction shared by the simulated cell's commands."""

from __future__ import annotations

import argparse

from core.config import CellConfig, load_config
from core.errors import UserError
from sim.levels import LEVELS
from sim.scene import BINS


def add_cell_arguments(parser: argparse.ArgumentParser) -> None:
    """--level, --seed, --camera-height, --bin, --config."""
    parser.add_argument("--level", choices=LEVELS, default="easy", help="heap level (Table I)")
    parser.add_argument("--seed", type=int, default=0, help="heap seed (reproducible)")
    parser.add_argument(
        "--camera-height", type=float, default=None, help="camera height above the bin floor, m"
    )
    parser.add_argument("--bin", choices=tuple(BINS), default="yellow", help="which bin")
    parser.add_argument("--config", default=None, help="cell configuration file (TOML)")


def cell_config(args: argparse.Namespace) -> CellConfig:
    """The configuration named by --config, with a checked --camera-height."""
    cfg = load_config(args.config)
    if args.camera_height is not None and not 0.3 <= args.camera_height <= 2.5:
        raise UserError(f"--camera-height {args.camera_height}: must lie between 0.3 and 2.5 m")
    return cfg
