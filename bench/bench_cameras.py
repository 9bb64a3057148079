"""Times the RealSense backend on a librealsense playback: record N sets (640x480 z16 + rgb8) through a
software device, then capture them through `RealSenseCamera` (align, conversion, Frame). Run:
`.venv/bin/python -m bench.bench_cameras [--sets 30]`."""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from core.config import CameraConfig
from robot.cameras.realsense import RealSenseCamera
from robot.cameras.recorder import Geometry, record, scene
from robot.interfaces import DeviceError


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sets", type=int, default=30)
    args = ap.parse_args()
    g = Geometry()
    depths, colors = scene(g, args.sets)
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        rec = record(Path(d) / "bench.db3", depths, colors, g)
        t_rec = time.perf_counter() - t0
        cam = RealSenseCamera(
            CameraConfig(backend="realsense", playback_file=str(rec.path), frame_timeout_s=0.5)
        )
        t0 = time.perf_counter()
        cam.connect()
        t_open = time.perf_counter() - t0
        cpu, frames = [], 0
        while True:
            t0 = time.process_time()  # this process's CPU time: align and conversion, not the wait for a set
            try:
                cam.capture()
            except DeviceError:
                break
            cpu.append(time.process_time() - t0)
            frames += 1
        cam.disconnect()
    print(f"record {args.sets} sets (with {rec.path.suffix} writing): {t_rec:.2f} s")
    print(f"open the playback: {1000 * t_open:.0f} ms; {frames} of {args.sets - 1} sets returned")
    print(
        f"capture() CPU time per frame (align, convert, all threads): {1000 * np.median(cpu):.1f} ms median"
    )
    cam2 = RealSenseCamera(CameraConfig(backend="realsense"))
    t0 = time.perf_counter()
    try:
        cam2.connect()
    except DeviceError as e:
        print(f"connect() with no camera: {1000 * (time.perf_counter() - t0):.1f} ms ({e})")


if __name__ == "__main__":
    main()
