"""`seg2grasp sim-frame`: build a seeded heap in the simulated cell and write one frame with ground truth.

Examples:
    seg2grasp sim-frame --level easy --seed 0 --out /tmp/frame_easy
    seg2grasp sim-frame --level hard --seed 3 --camera-height 1.0 --bin basket --out /tmp/frame_hard
    seg2grasp detect /tmp/frame_easy --json     # then run the pipeline on it

The directory holds color.png, depth.png, camera.json (with T_world_camera), masks.png (instance ids,
1-based) and objects.json (id -> category, shape, mass, size, position, visible pixels).
"""

from __future__ import annotations

import argparse
import time

from sim.commands.common import add_cell_arguments, cell_config


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_cell_arguments(parser)
    parser.add_argument("--out", required=True, help="frame directory to write (replaced atomically)")


def run(args: argparse.Namespace) -> int:
    from core.frame import save_frame
    from sim.cell import SimCell

    cfg = cell_config(args)
    t0 = time.perf_counter()
    cell = SimCell(cfg, args.level, args.seed, args.bin, args.camera_height, time_scale=0.0)
    try:
        frame = cell.render()
        out = save_frame(frame, args.out)
        n = len(cell.remaining_objects())
    finally:
        cell.close()
    print(
        f"{out}: {args.level} heap, seed {args.seed}, {n} objects in the {args.bin} bin, "
        f"{len(frame.gt_objects or {})} visible, camera {cell.camera_height:.2f} m "
        f"({time.perf_counter() - t0:.1f} s)"
    )
    return 0
