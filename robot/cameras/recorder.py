"""librealsense recordings made without a camera: a `software_device` with a depth and a colour sensor of
known intrinsics, extrinsics and depth units, its frames written by the SDK's recorder (.db3 with
pyrealsense2 2.59) for `rs.pipeline` to play back (`rs.pipeline` cannot open a software device itself).
The RealSense tests build their fixtures with it, `bench/bench_cameras.py` times playback on it, and a
recording made here plays through `camera.playback_file` like one from a real camera."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyrealsense2 as rs

FRAME_MS = 100.0
"""Sets are injected this far apart, in device timestamps and in wall time: a recording plays back in real
time (at the pace it was recorded, as a camera delivers), which leaves a loaded machine time to read each."""


@dataclass
class Geometry:
    width: int = 640
    height: int = 480
    depth_k: tuple[float, float, float, float] = (600.0, 600.0, 319.5, 239.5)
    """fx, fy, cx, cy of the depth sensor."""
    color_k: tuple[float, float, float, float] = (615.0, 612.0, 322.0, 244.0)
    baseline_m: float = 0.015
    """Depth-to-colour translation along x (a D435's colour imager sits beside the left IR one)."""
    depth_units: float = 0.001
    """Metres per depth unit."""


@dataclass
class Recording:
    path: Path
    depths: list[np.ndarray]
    """Injected z16 images, in depth units."""
    colors: list[np.ndarray]
    """Injected rgb8 images."""
    timestamps_ms: list[float]
    serial: str


def _intrinsics(g: Geometry, k: tuple[float, float, float, float]) -> rs.intrinsics:
    i = rs.intrinsics()
    i.width, i.height = g.width, g.height
    i.fx, i.fy, i.ppx, i.ppy = k
    i.model = rs.distortion.brown_conrady
    i.coeffs = [0.0] * 5
    return i


def scene(g: Geometry, n: int, seed: int = 0) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """n depth images (a tilted floor about 0.7 m away with two boxes that move between frames, in depth
    units) and n random colour images."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0 : g.height, 0 : g.width]
    depths, colors = [], []
    for k in range(n):
        z = 0.70 + 0.0002 * xx + 0.0001 * yy
        z[100 + 5 * k : 160 + 5 * k, 200:300] = 0.55
        z[300:380, 400 + 4 * k : 460 + 4 * k] = 0.62
        z[:6] = 0.0  # a band of no readings
        depths.append(np.round(z / g.depth_units).astype(np.uint16))
        colors.append(rng.integers(0, 256, (g.height, g.width, 3), dtype=np.uint8))
    return depths, colors


def _device(g: Geometry, serial: str) -> tuple[rs.software_device, list, list]:
    """A software D435: (device, [depth, colour] sensors, [depth, colour] profiles)."""
    dev = rs.software_device()
    dev.register_info(rs.camera_info.serial_number, serial)
    dev.register_info(rs.camera_info.name, "Intel RealSense D435 (software device)")
    dev.register_info(rs.camera_info.firmware_version, "5.16.0.1")
    sensors = [dev.add_sensor("Stereo Module"), dev.add_sensor("RGB Camera")]
    profiles = []
    for sensor, uid, stream, fmt, bpp, k in (
        (sensors[0], 11, rs.stream.depth, rs.format.z16, 2, g.depth_k),
        (sensors[1], 12, rs.stream.color, rs.format.rgb8, 3, g.color_k),
    ):
        vs = rs.video_stream()
        vs.type, vs.index, vs.uid = stream, 0, uid
        vs.width, vs.height, vs.fps, vs.bpp, vs.fmt = g.width, g.height, 30, bpp, fmt
        vs.intrinsics = _intrinsics(g, k)
        profiles.append(sensor.add_video_stream(vs, True))
    sensors[0].add_read_only_option(rs.option.depth_units, g.depth_units)
    ext = rs.extrinsics()
    ext.rotation = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    ext.translation = [g.baseline_m, 0.0, 0.0]
    profiles[0].register_extrinsics_to(profiles[1], ext)
    dev.create_matcher(rs.matchers.default)
    return dev, sensors, profiles


def _inject(
    g: Geometry, sensors: list, profiles: list, k: int, d: np.ndarray, c: np.ndarray, t: float
) -> None:
    for sensor, prof, img, bpp in ((sensors[0], profiles[0], d, 2), (sensors[1], profiles[1], c, 3)):
        f = rs.software_video_frame()
        f.pixels, f.stride, f.bpp = img, g.width * bpp, bpp
        f.timestamp, f.domain, f.frame_number = t, rs.timestamp_domain.hardware_clock, k + 1
        f.profile = prof.as_video_stream_profile()
        if bpp == 2:
            f.depth_units = g.depth_units
        sensor.on_video_frame(f)


def record(
    path: Path,
    depths: list[np.ndarray],
    colors: list[np.ndarray],
    g: Geometry | None = None,
    timestamps_ms: list[float] | None = None,
    serial: str = "SW0001",
) -> Recording:
    """Record the sets (depth k, colour k), frame numbers 1, 2, ..., through a software device into `path`."""
    g = g or Geometry()
    ts = timestamps_ms or [1000.0 + FRAME_MS * k for k in range(len(depths))]
    dev, sensors, profiles = _device(g, serial)
    rec = rs.recorder(str(path), dev)
    queue = rs.frame_queue(100)
    rec_sensors = rec.query_sensors()
    for s, p in zip(rec_sensors, profiles, strict=True):
        s.open(p)
        s.start(queue)
    for k, (d, c, t) in enumerate(zip(depths, colors, ts, strict=True)):
        _inject(g, sensors, profiles, k, d, c, t)
        time.sleep(FRAME_MS / 1000.0)
    for s in rec_sensors:
        s.stop()
        s.close()
    del rec  # the recorder writes the file when it goes
    return Recording(path, depths, colors, ts, serial)
