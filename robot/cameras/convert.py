"""Conversion of the SDKs' buffers into the project's `Frame`, shared by every camera backend.

Plain functions of numpy arrays (any thread). Each SDK hands its images over in its own layout:
- pyrealsense2: colour `rgb8` (H, W, 3) uint8, depth `z16` (H, W) uint16 in units of the sensor's depth scale
  (metres per unit, 0.001 on most D400 models);
- pyorbbecsdk2: `get_data()` is a flat uint8 buffer for every format (depth Y16 is little-endian uint16 pairs,
  colour RGB / BGR / BGRA / MJPG), and `get_depth_scale()` is millimetres per unit;
- pyk4a: colour BGRA32 (H, W, 4) uint8, `transformed_depth` (H, W) uint16 in millimetres.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from core.frame import Frame, Intrinsics
from robot.interfaces import DeviceError

COLOR_LAYOUTS = ("rgb", "bgr", "bgra", "rgba", "mjpg")


@dataclass
class RawCapture:
    """One colour image and the depth registered to it, as a backend read them from its SDK."""

    rgb: npt.NDArray[np.uint8]
    """(H, W, 3) RGB."""
    depth_m: npt.NDArray[np.float32]
    """(H, W) depth along the optical axis, metres, 0 = no reading; aligned to `rgb`."""
    intrinsics: Intrinsics
    """Of the colour image (the depth is registered to it)."""
    color_timestamp_s: float
    """The device's timestamp of the colour image, seconds."""
    depth_timestamp_s: float
    """The device's timestamp of the depth image, seconds."""
    frame_number: int = 0
    extra: dict[str, Any] = field(default_factory=dict)
    """Backend-specific metadata (timestamp domain, distortion model and coefficients), into Frame.meta."""


def color_to_rgb(data: npt.ArrayLike, width: int, height: int, layout: str) -> npt.NDArray[np.uint8]:
    """An SDK colour buffer (flat or image-shaped uint8) in `layout` (rgb, bgr, bgra, rgba, mjpg) as a new
    (H, W, 3) RGB array. Raises DeviceError naming what does not fit."""
    buf = np.asarray(data, dtype=np.uint8)
    if layout == "mjpg":
        bgr = cv2.imdecode(buf.reshape(-1), cv2.IMREAD_COLOR)
        if bgr is None or bgr.shape[:2] != (height, width):
            raise DeviceError(f"colour frame: not a {width}x{height} MJPG image")
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    channels = {"rgb": 3, "bgr": 3, "bgra": 4, "rgba": 4}.get(layout)
    if channels is None:
        raise DeviceError(f"colour frame: unsupported layout {layout!r} (one of {', '.join(COLOR_LAYOUTS)})")
    if buf.size != width * height * channels:
        raise DeviceError(
            f"colour frame: {buf.size} bytes do not make a {width}x{height} {layout} image "
            f"({width * height * channels} expected)"
        )
    img = buf.reshape(height, width, channels)
    if layout == "rgb":
        return img.copy()
    if layout == "rgba":
        return np.ascontiguousarray(img[:, :, :3])
    return np.ascontiguousarray(img[:, :, 2::-1])  # bgr / bgra: reverse the first three channels


def depth_to_metres(
    data: npt.ArrayLike, width: int, height: int, metres_per_unit: float
) -> npt.NDArray[np.float32]:
    """An SDK depth buffer (uint16 image, or its flat little-endian bytes) as a new (H, W) float32 array in
    metres; 0 stays 0 (no reading). Raises DeviceError naming what does not fit."""
    if not metres_per_unit > 0:
        raise DeviceError(f"depth frame: depth scale must be positive, got {metres_per_unit}")
    arr = np.asarray(data)
    if arr.dtype == np.uint8:
        if arr.size != width * height * 2:
            raise DeviceError(
                f"depth frame: {arr.size} bytes do not make a {width}x{height} 16-bit image "
                f"({width * height * 2} expected)"
            )
        arr = np.ascontiguousarray(arr).reshape(-1).view("<u2")
    if arr.dtype != np.uint16 or arr.size != width * height:
        raise DeviceError(
            f"depth frame: expected {width}x{height} uint16 values, got {arr.dtype} x {arr.size}"
        )
    units = arr.reshape(height, width).astype(np.float64)
    return (units * metres_per_unit).astype(np.float32)


def to_frame(
    raw: RawCapture,
    T_world_camera: npt.NDArray[np.float64] | None,
    meta: dict[str, Any],  # noqa: N803
) -> Frame:
    """A `Frame` of a raw capture, with its pose (or None) and metadata. Raises DeviceError when the depth
    and colour images do not have the intrinsics' size."""
    k = raw.intrinsics
    if raw.rgb.shape != (k.height, k.width, 3) or raw.depth_m.shape != (k.height, k.width):
        raise DeviceError(
            f"capture: colour {raw.rgb.shape[1]}x{raw.rgb.shape[0]} and depth "
            f"{raw.depth_m.shape[1]}x{raw.depth_m.shape[0]} do not match the intrinsics' {k.width}x{k.height}"
        )
    pose = None if T_world_camera is None else np.array(T_world_camera, dtype=np.float64)
    return Frame(raw.rgb, raw.depth_m, k, pose, meta={**raw.extra, **meta})
