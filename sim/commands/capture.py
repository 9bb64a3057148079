"""`seg2grasp capture`: one frame from the cell's camera (`camera.backend`), written in the frame format.

Examples:

    seg2grasp capture --config cell.toml --out /tmp/frame
    seg2grasp detect /tmp/frame --json

A real camera (realsense, orbbec, azure-kinect) is opened, one frame with advancing timestamps is taken and
the camera is closed; the simulated camera (`sim`) renders the cell's seeded heap. The frame carries
T_world_camera when `camera.T_base_camera` is set (or from the simulator). A missing camera, a missing SDK
or a camera that delivers nothing within `camera.frame_timeout_s` gives one `error:` line.
"""

from __future__ import annotations

import argparse
import time


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = "Examples:\n\n" + __doc__.split("Examples:\n\n", 1)[1] + "\nSee docs/cameras.md."
    parser.add_argument("--config", default=None, help="cell configuration file (TOML)")
    parser.add_argument("--out", required=True, help="frame directory to write (replaced atomically)")


def run(args: argparse.Namespace) -> int:
    from core.config import load_config
    from core.errors import UserError
    from core.frame import save_frame
    from robot import devices
    from robot.interfaces import DeviceError

    cfg = load_config(args.config)
    sim_cell = None
    if cfg.camera.backend == "sim":
        from sim.cell import SimCell

        sim_cell = SimCell(cfg, time_scale=0.0)
    try:
        camera = devices.make_camera(cfg, sim_cell)
        t0 = time.perf_counter()
        try:
            camera.connect()
            t1 = time.perf_counter()
            frame = camera.capture()
            t2 = time.perf_counter()
        except DeviceError as e:
            raise UserError(f"camera ({cfg.camera.backend}): {e}") from None
        finally:
            camera.disconnect()
    finally:
        if sim_cell is not None:
            sim_cell.close()
    out = save_frame(frame, args.out)
    k = frame.intrinsics
    valid = frame.depth[frame.depth > 0]
    median = f"{float(valid.size and sorted(valid.ravel())[valid.size // 2]):.3f} m" if valid.size else "none"
    source = " ".join(
        str(frame.meta.get(key, "")) for key in ("source", "model", "serial") if frame.meta.get(key)
    )
    pose = "with T_world_camera" if frame.T_world_camera is not None else "without a camera pose"
    print(
        f"{out}: {k.width}x{k.height} frame from {source}, {pose}, median depth {median} "
        f"(open {1000 * (t1 - t0):.0f} ms, capture {1000 * (t2 - t1):.0f} ms)"
    )
    return 0
