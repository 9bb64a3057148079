"""The on-disk RGB-D frame format, its loader and its writer. Every frame enters the project here.

A frame is a directory:

- `color.png`: 8-bit RGB, H x W.
- `depth.png`: 16-bit, depth along the optical axis in millimetres, 0 = no reading.
- `camera.json`: `{"width", "height", "fx", "fy", "cx", "cy"}` and optionally `"T_world_camera"`, a 4x4
  row-major matrix (world z up, the bin floor's normal). Without it, results are in the camera frame.
- optional ground truth from the simulator: `masks.png` (16-bit instance ids, 0 = background) and
  `objects.json` (`{"<id>": {"category": ..., ...}}`).

`load_frame` validates all of it and raises `FrameError` with one line naming what is wrong.
Camera frame convention: OpenCV (x right, y down, z forward along the optical axis).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from core.errors import FrameError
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


def load_frame(path: str | Path) -> Frame:
    """Load and validate a frame directory. Raises FrameError with one clear line."""
    d = Path(path)
    if not d.is_dir():
        raise FrameError(f"frame directory not found: {d}")
    for name in ("color.png", "depth.png", "camera.json"):
        if not (d / name).is_file():
            raise FrameError(f"{d}: missing {name}")
    color_bgr = cv2.imread(str(d / "color.png"), cv2.IMREAD_COLOR)
    if color_bgr is None:
        raise FrameError(f"{d / 'color.png'}: not a readable PNG image")
    color = cv2.cvtColor(color_bgr, cv2.COLOR_BGR2RGB)
    depth_raw = cv2.imread(str(d / "depth.png"), cv2.IMREAD_UNCHANGED)
    if depth_raw is None:
        raise FrameError(f"{d / 'depth.png'}: not a readable PNG image")
    if depth_raw.dtype != np.uint16 or depth_raw.ndim != 2:
        raise FrameError(
            f"{d / 'depth.png'}: expected a 16-bit single-channel PNG, got {depth_raw.dtype} "
            f"with shape {depth_raw.shape}"
        )
    if color.shape[:2] != depth_raw.shape:
        raise FrameError(
            f"{d}: color.png is {color.shape[1]}x{color.shape[0]} but depth.png is "
            f"{depth_raw.shape[1]}x{depth_raw.shape[0]} (W x H)"
        )
    if not np.any(depth_raw):
        raise FrameError(f"{d / 'depth.png'}: every depth pixel is 0 (no readings)")
    intrinsics, pose = _read_camera(d / "camera.json", depth_raw.shape)
    gt_masks = None
    if (d / "masks.png").is_file():
        gt_masks = cv2.imread(str(d / "masks.png"), cv2.IMREAD_UNCHANGED)
        if gt_masks is None or gt_masks.ndim != 2 or gt_masks.shape != depth_raw.shape:
            raise FrameError(
                f"{d / 'masks.png'}: expected a 16-bit image of the depth image's size "
                f"{depth_raw.shape[1]}x{depth_raw.shape[0]}"
            )
        gt_masks = gt_masks.astype(np.uint16)
    gt_objects = None
    if (d / "objects.json").is_file():
        gt_objects = _read_json(d / "objects.json")
        if not isinstance(gt_objects, dict):
            raise FrameError(f"{d / 'objects.json'}: expected a JSON object (id -> properties)")
    depth = depth_raw.astype(np.float32) / 1000.0
    return Frame(color, depth, intrinsics, pose, gt_masks, gt_objects, {"path": str(d)})


def load_masks(path: str | Path, shape: tuple[int, int]) -> npt.NDArray[np.uint16]:
    """Load a 16-bit instance-id PNG and check it matches an (H, W) shape. Raises FrameError."""
    p = Path(path)
    m = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if m is None:
        raise FrameError(f"{p}: not a readable PNG image")
    if m.ndim != 2:
        raise FrameError(f"{p}: expected a single-channel instance-id image, got shape {m.shape}")
    if m.shape != tuple(shape):
        raise FrameError(
            f"{p}: masks are {m.shape[1]}x{m.shape[0]} but the frame is {shape[1]}x{shape[0]} (W x H)"
        )
    return m.astype(np.uint16)


def save_masks(masks: npt.NDArray[np.integer], path: str | Path) -> None:
    """Write instance ids, shape (H, W), as a 16-bit PNG."""
    if not cv2.imwrite(str(path), masks.astype(np.uint16)):
        raise FrameError(f"{path}: could not write the masks PNG")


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
    """A JSON file's value. Raises FrameError for bytes that are not UTF-8 JSON."""
    try:
        return json.loads(p.read_bytes().decode("utf-8"))
    except UnicodeDecodeError as e:
        raise FrameError(f"{p}: not UTF-8 text ({e.reason} at byte {e.start})") from None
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
