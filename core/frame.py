"""The on-disk RGB-D frame format, its loader and its writer. Every frame enters the project here.

A frame is a directory:

- `color.png`: 8-bit RGB, H x W.
- `depth.png`: 16-bit, depth along the optical axis in millimetres, 0 = no reading.
- `camera.json`: `{"width", "height", "fx", "fy", "cx", "cy"}` and optionally `"T_world_camera"`, a 4x4
  row-major matrix (world z up, the bin floor's normal). Without it, results are in the camera frame.
- optional ground truth from the simulator: `masks.png` (16-bit instance ids, 0 = background) and
  `objects.json` (`{"<id>": {"category": ..., ...}}`).

`load_frame` validates all of it and raises `FrameError` with one line naming what is wrong; a frame larger
than `MAX_FRAME_PIXELS` (4096 x 3072) is refused from the PNG headers, before anything is decoded.
Camera frame convention: OpenCV (x right, y down, z forward along the optical axis).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import struct
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from core.errors import FrameError
from core.files import read_bytes, read_text
from core.transforms import rigid_problem


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of the depth-registered colour image, pixels."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def to_json(self) -> dict[str, Any]:
        return {
            "width": self.width,
            "height": self.height,
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
        }


@dataclass
class Frame:
    """One RGB-D capture. Arrays are organised (image-shaped)."""

    color: npt.NDArray[np.uint8]
    """RGB image, shape (H, W, 3)."""
    depth: npt.NDArray[np.float32]
    """Depth along the optical axis in metres, shape (H, W); 0 where there is no reading."""
    intrinsics: Intrinsics
    T_world_camera: npt.NDArray[np.float64] | None = None
    """4x4 pose of the camera in the world frame (z up), or None: results stay in the camera frame."""
    gt_masks: npt.NDArray[np.uint16] | None = None
    """Ground-truth instance ids, shape (H, W), 0 = background (simulator only)."""
    gt_objects: dict[str, dict[str, Any]] | None = None
    """Ground-truth object properties by id string (simulator only)."""
    meta: dict[str, Any] = field(default_factory=dict)
    """Free-form extras (capture time, source); not written to disk."""

    @property
    def shape(self) -> tuple[int, int]:
        return self.depth.shape  # type: ignore[return-value]

    @property
    def valid(self) -> npt.NDArray[np.bool_]:
        """Pixels with a depth reading, shape (H, W)."""
        return self.depth > 0

    def points_camera(self) -> npt.NDArray[np.float32]:
        """Organised point cloud in the camera frame, shape (H, W, 3); invalid pixels are (0, 0, 0)."""
        k = self.intrinsics
        h, w = self.depth.shape
        u = (np.arange(w, dtype=np.float32) - k.cx) / k.fx
        v = (np.arange(h, dtype=np.float32) - k.cy) / k.fy
        z = self.depth
        return np.stack([z * u[None, :], z * v[:, None], z], axis=-1).astype(np.float32, copy=False)

    def points_world(self) -> npt.NDArray[np.float32]:
        """Organised point cloud in the world frame (camera frame without a pose), shape (H, W, 3)."""
        pts = self.points_camera()
        if self.T_world_camera is None:
            return pts
        r = self.T_world_camera[:3, :3].astype(np.float32)
        t = self.T_world_camera[:3, 3].astype(np.float32)
        out = pts @ r.T + t
        out[~self.valid] = 0.0
        return out


MAX_FRAME_WIDTH, MAX_FRAME_HEIGHT = 4096, 3072
MAX_FRAME_PIXELS = MAX_FRAME_WIDTH * MAX_FRAME_HEIGHT
"""The largest frame accepted: 4096 x 3072 pixels (12.6 megapixels, the largest colour mode of the supported
cameras), in either orientation. A larger PNG is refused from its header, before any decoding."""
MAX_PNG_BYTES = 8 * MAX_FRAME_PIXELS
"""A frame's PNG file larger than this is refused before it is read (RGBA at 16 bits per channel)."""
MAX_JSON_BYTES = 16 * 1024 * 1024
"""camera.json and objects.json larger than this are refused before they are read."""
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNG_GREY = 0
"""IHDR colour type of a single-channel image."""


@dataclass(frozen=True)
class PngHeader:
    """What a PNG's IHDR chunk says (read without decoding the image)."""

    path: Path
    width: int
    height: int
    bit_depth: int
    colour_type: int

    @property
    def shape(self) -> tuple[int, int]:
        return self.height, self.width


def png_header(path: str | Path) -> PngHeader:
    """The PNG's size and pixel format from its first 26 bytes; refuses anything that is not a PNG and a
    frame larger than MAX_FRAME_PIXELS (or than 4096 x 3072 either way) before it is decoded. Raises
    FrameError."""
    p = Path(path)
    if not p.exists():
        raise FrameError(f"{p}: not a readable PNG image (no such file)")
    head = read_bytes(p, MAX_PNG_BYTES, FrameError, "image", prefix=26)
    if len(head) < 26 or head[:8] != PNG_SIGNATURE or head[12:16] != b"IHDR":
        raise FrameError(f"{p}: not a PNG image")
    width, height = struct.unpack(">II", head[16:24])
    if width * height > MAX_FRAME_PIXELS or max(width, height) > MAX_FRAME_WIDTH:
        raise FrameError(
            f"{p}: {width}x{height} pixels is larger than the largest frame accepted, "
            f"{MAX_FRAME_WIDTH}x{MAX_FRAME_HEIGHT} (W x H)"
        )
    return PngHeader(p, width, height, head[24], head[25])


def _decode_png(h: PngHeader, flags: int) -> npt.NDArray[Any]:
    """Decode a checked PNG from memory (no OpenCV warning reaches the console). Raises FrameError."""
    data = np.frombuffer(read_bytes(h.path, MAX_PNG_BYTES, FrameError, "image"), np.uint8)
    img = cv2.imdecode(data, flags)
    if img is None or img.shape[:2] != h.shape:
        raise FrameError(f"{h.path}: not a readable PNG image (damaged or truncated)")
    return img


def _single_channel(h: PngHeader, bits: tuple[int, ...], what: str) -> None:
    if h.colour_type != PNG_GREY or h.bit_depth not in bits:
        raise FrameError(
            f"{h.path}: expected a {what} single-channel PNG, "
            f"got {h.bit_depth}-bit colour type {h.colour_type}"
        )


def load_frame(path: str | Path) -> Frame:
    """Load and validate a frame directory. Raises FrameError with one clear line."""
    d = Path(path)
    if not d.is_dir():
        raise FrameError(f"frame directory not found: {d}")
    for name in ("color.png", "depth.png", "camera.json"):
        if not (d / name).is_file():
            raise FrameError(f"{d}: missing {name}")
    color_h, depth_h = png_header(d / "color.png"), png_header(d / "depth.png")
    _single_channel(depth_h, (16,), "16-bit")
    if color_h.shape != depth_h.shape:
        raise FrameError(
            f"{d}: color.png is {color_h.width}x{color_h.height} but depth.png is "
            f"{depth_h.width}x{depth_h.height} (W x H)"
        )
    masks_h = png_header(d / "masks.png") if (d / "masks.png").is_file() else None
    if masks_h is not None:
        _single_channel(masks_h, (8, 16), "8- or 16-bit")
        if masks_h.shape != depth_h.shape:
            raise FrameError(
                f"{masks_h.path}: expected a 16-bit image of the depth image's size "
                f"{depth_h.width}x{depth_h.height}"
            )
    intrinsics, pose = _read_camera(d / "camera.json", depth_h.shape)
    gt_objects = None
    if (d / "objects.json").is_file():
        gt_objects = _read_json(d / "objects.json")
        if not isinstance(gt_objects, dict):
            raise FrameError(f"{d / 'objects.json'}: expected a JSON object (id -> properties)")
    depth_raw = _decode_png(depth_h, cv2.IMREAD_UNCHANGED)
    if not np.any(depth_raw):
        raise FrameError(f"{d / 'depth.png'}: every depth pixel is 0 (no readings)")
    color = cv2.cvtColor(_decode_png(color_h, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    gt_masks = None if masks_h is None else _decode_png(masks_h, cv2.IMREAD_UNCHANGED).astype(np.uint16)
    depth = depth_raw.astype(np.float32) / 1000.0
    return Frame(color, depth, intrinsics, pose, gt_masks, gt_objects, {"path": str(d)})


def load_masks(path: str | Path, shape: tuple[int, int]) -> npt.NDArray[np.uint16]:
    """Load an 8- or 16-bit instance-id PNG and check it matches an (H, W) shape. Raises FrameError."""
    h = png_header(path)
    if h.colour_type != PNG_GREY:
        raise FrameError(
            f"{h.path}: expected a single-channel instance-id image, got colour type {h.colour_type}"
        )
    if h.shape != tuple(shape):
        raise FrameError(
            f"{h.path}: masks are {h.width}x{h.height} but the frame is {shape[1]}x{shape[0]} (W x H)"
        )
    return _decode_png(h, cv2.IMREAD_UNCHANGED).astype(np.uint16)


def check_png_destination(path: str | Path) -> Path:
    """Where a PNG may be written: a name ending in .png in a directory that exists (check it before the
    work whose result it will hold). Raises FrameError."""
    p = Path(path)
    if p.is_dir():
        raise FrameError(f"{p}: is a directory: give a file name ending in .png")
    if p.suffix.lower() != ".png":
        raise FrameError(f"{p}: the file name must end in .png")
    if not p.parent.is_dir():
        raise FrameError(f"{p}: could not write the PNG: no directory {p.parent}")
    return p


def save_masks(masks: npt.NDArray[np.integer], path: str | Path) -> None:
    """Write instance ids, shape (H, W), as a 16-bit PNG."""
    p = check_png_destination(path)
    if not cv2.imwrite(str(p), masks.astype(np.uint16)):
        raise FrameError(f"{p}: could not write the masks PNG")


def save_frame(frame: Frame, path: str | Path) -> Path:
    """Write a frame directory atomically: into a temporary sibling, then one rename.

    A process killed mid-way leaves either no frame directory or a complete one (never a partial frame).
    """
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", dir=dest.parent))
    try:
        cv2.imwrite(str(tmp / "color.png"), cv2.cvtColor(frame.color, cv2.COLOR_RGB2BGR))
        depth_mm = np.clip(np.round(np.nan_to_num(frame.depth) * 1000.0), 0, 65535).astype(np.uint16)
        cv2.imwrite(str(tmp / "depth.png"), depth_mm)
        cam: dict[str, Any] = frame.intrinsics.to_json()
        if frame.T_world_camera is not None:
            cam["T_world_camera"] = np.asarray(frame.T_world_camera, dtype=float).tolist()
        (tmp / "camera.json").write_text(json.dumps(cam, indent=1))
        if frame.gt_masks is not None:
            cv2.imwrite(str(tmp / "masks.png"), frame.gt_masks.astype(np.uint16))
        if frame.gt_objects is not None:
            (tmp / "objects.json").write_text(json.dumps(frame.gt_objects, indent=1))
        for f in tmp.iterdir():
            with open(f, "rb") as fh:
                os.fsync(fh.fileno())
        if dest.exists():
            shutil.rmtree(dest)
        os.rename(tmp, dest)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return dest


def _read_json(p: Path) -> Any:
    """A JSON file's value. Raises FrameError for a file that is too large or is not UTF-8 JSON."""
    try:
        return json.loads(read_text(p, MAX_JSON_BYTES, FrameError))
    except json.JSONDecodeError as e:
        raise FrameError(f"{p}: not valid JSON: {e}") from None
    except RecursionError:
        raise FrameError(f"{p}: JSON nested too deeply") from None


def _read_camera(p: Path, shape: tuple[int, int]) -> tuple[Intrinsics, npt.NDArray[np.float64] | None]:
    cam = _read_json(p)
    if not isinstance(cam, dict):
        raise FrameError(f"{p}: expected a JSON object")
    missing = [k for k in ("width", "height", "fx", "fy", "cx", "cy") if k not in cam]
    if missing:
        raise FrameError(f"{p}: missing {', '.join(missing)}")
    vals: dict[str, float] = {}
    for k in ("width", "height", "fx", "fy", "cx", "cy"):
        v = cam[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise FrameError(f"{p}: {k} must be a finite number, got {v!r}")
        vals[k] = float(v)
    if vals["fx"] <= 0 or vals["fy"] <= 0:
        raise FrameError(f"{p}: fx and fy must be positive")
    h, w = shape
    if (int(vals["width"]), int(vals["height"])) != (w, h):
        raise FrameError(
            f"{p}: camera is {int(vals['width'])}x{int(vals['height'])} but the images are {w}x{h} (W x H)"
        )
    k = Intrinsics(w, h, vals["fx"], vals["fy"], vals["cx"], vals["cy"])
    pose = None
    if cam.get("T_world_camera") is not None:
        problem = rigid_problem(cam["T_world_camera"])
        if problem:
            raise FrameError(f"{p}: T_world_camera {problem}")
        pose = np.asarray(cam["T_world_camera"], dtype=np.float64)
    return k, pose
