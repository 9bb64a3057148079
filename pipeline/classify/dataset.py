"""The mask-category folder: masked object images, one folder per category (the paper's `mask-category` set).

Layout, as `seg2grasp dataset --mask-category` writes it and `seg2grasp train-classifier` reads it:

- `DIR/<category>/<object>__<view>.png`: one masked image of one object. RGBA: the alpha channel is the
  object's mask (alpha > 0 inside); an RGB or grey image counts every pixel that is not pure black as
  inside (product photos on a black background). The part of the name before the last `__` names the
  object, so that all views of one object fall on the same side of the held-out split; a name without
  `__` is an object of its own.
- optional `DIR/<category>/<object>__<view>.depth.png`: 16-bit depth of the same pixels in units of
  DEPTH_UNIT_M (0 = no reading), and `DIR/index.json` with each image's camera: `{"format", "version",
  "images": {"<category>/<file>.png": {"intrinsics": {"width", "height", "fx", "fy", "cx", "cy"},
  "T_world_camera": 4x4, ...}}}`. With both, an image is also an RGB-D view (`MaskImage.rgbd`), which the
  weight-free `exemplar` classifier needs.

`split` holds out a seeded share of each category's objects (not of its images: the views of a held-out
object are never trained on), so the held-out score is the score on unseen objects.

Threads: plain functions, any thread.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from core.errors import UserError, one_line
from core.frame import Frame, Intrinsics

FORMAT = "seg2grasp-mask-category"
VERSION = 1
DEPTH_UNIT_M = 1e-4
"""Depth sidecars store depth in units of 0.1 mm (up to 6.5 m)."""
DEPTH_SUFFIX = ".depth.png"
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
GROUP_SEPARATOR = "__"


@dataclass(frozen=True)
class MaskImage:
    """One masked image of a mask-category folder."""

    path: Path
    category: str
    group: str
    """The object it shows (views of one object share it)."""
    camera: dict[str, Any] | None = None
    """Its entry of index.json (intrinsics, T_world_camera, ...), if the folder has one."""

    def load(self) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.bool_]]:
        """The image as RGB (H, W, 3) uint8 and its mask (H, W) bool. Raises UserError (one line)."""
        img = cv2.imread(str(self.path), cv2.IMREAD_UNCHANGED)
        if img is None or img.ndim not in (2, 3) or img.dtype != np.uint8:
            raise UserError(f"{self.path}: not an 8-bit image")
        if img.ndim == 2:
            img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
        if img.shape[2] == 4:
            mask = img[..., 3] > 0
            rgb = cv2.cvtColor(img[..., :3], cv2.COLOR_BGR2RGB)
        else:
            rgb = cv2.cvtColor(img[..., :3], cv2.COLOR_BGR2RGB)
            mask = rgb.any(axis=2)
        return rgb, mask

    @property
    def depth_path(self) -> Path:
        return self.path.with_name(self.path.name[: -len(self.path.suffix)] + DEPTH_SUFFIX)

    def rgbd(self) -> tuple[Frame, npt.NDArray[np.bool_]] | None:
        """The view as a Frame (colour, depth, the crop's intrinsics, T_world_camera) and its mask, or None
        when the folder has no depth or camera for it."""
        if self.camera is None or not self.depth_path.is_file():
            return None
        rgb, mask = self.load()
        raw = cv2.imread(str(self.depth_path), cv2.IMREAD_UNCHANGED)
        if raw is None or raw.dtype != np.uint16 or raw.shape != mask.shape:
            raise UserError(f"{self.depth_path}: not a 16-bit depth image of the size of {self.path.name}")
        try:
            k = self.camera["intrinsics"]
            intr = Intrinsics(int(k["width"]), int(k["height"]), k["fx"], k["fy"], k["cx"], k["cy"])
            pose = np.asarray(self.camera["T_world_camera"], np.float64).reshape(4, 4)
        except (KeyError, TypeError, ValueError) as e:
            raise UserError(f"index.json: bad camera for {self.path.name}: {one_line(e)}") from None
        depth = raw.astype(np.float32) * np.float32(DEPTH_UNIT_M)
        return Frame(rgb, depth, intr, pose, meta={"path": str(self.path)}), mask


def write_masked_image(
    path: Path,
    color: npt.NDArray[np.uint8],
    mask: npt.NDArray[np.bool_],
    depth: npt.NDArray[np.float32] | None = None,
) -> None:
    """Write one masked image (RGBA PNG, alpha = mask; RGB kept only inside the mask) and, with `depth`
    (metres, same size), its depth sidecar."""
    rgba = np.zeros((*mask.shape, 4), np.uint8)
    rgba[..., :3] = np.where(mask[..., None], cv2.cvtColor(color, cv2.COLOR_RGB2BGR), 0)
    rgba[..., 3] = np.where(mask, 255, 0)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), rgba):
        raise UserError(f"{path}: cannot write the image")
    if depth is not None:
        raw = np.clip(np.round(depth / DEPTH_UNIT_M), 0, 65535).astype(np.uint16)
        dpath = path.with_name(path.name[: -len(path.suffix)] + DEPTH_SUFFIX)
        if not cv2.imwrite(str(dpath), raw):
            raise UserError(f"{dpath}: cannot write the depth image")


def read_folder(root: Path) -> tuple[list[str], list[MaskImage]]:
    """The categories (sorted folder names) and every image of a mask-category folder, in a stable order.
    Raises UserError (one line) for a missing folder, fewer than two categories or a bad index.json."""
    if not root.is_dir():
        raise UserError(f"--data: not a directory: {root}")
    index: dict[str, Any] = {}
    if (root / "index.json").is_file():
        try:
            data = json.loads((root / "index.json").read_text())
            if data.get("format") != FORMAT:
                raise ValueError(f"format is not {FORMAT!r}")
            index = dict(data["images"])
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
            raise UserError(f"{root / 'index.json'}: not a mask-category index: {one_line(e)}") from None
    categories: list[str] = []
    items: list[MaskImage] = []
    for folder in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")):
        files = sorted(
            p
            for p in folder.iterdir()
            if p.suffix.lower() in IMAGE_SUFFIXES and not p.name.endswith(DEPTH_SUFFIX)
        )
        if not files:
            continue
        categories.append(folder.name)
        for f in files:
            stem = f.name[: -len(f.suffix)]
            group = stem.rsplit(GROUP_SEPARATOR, 1)[0] if GROUP_SEPARATOR in stem else stem
            items.append(MaskImage(f, folder.name, group, index.get(f"{folder.name}/{f.name}")))
    if len(categories) < 2:
        raise UserError(
            f"--data: {root} needs at least two category folders with images, found {len(categories)}"
        )
    return categories, items


def split(items: list[MaskImage], heldout: float, seed: int = 0) -> tuple[list[MaskImage], list[MaskImage]]:
    """(train, held-out): per category, round(heldout x its objects) objects, at least one when it has two
    or more, chosen by a seeded permutation; every view of a held-out object is held out."""
    if not 0.0 < heldout < 1.0:
        raise UserError(f"--heldout {heldout}: must lie strictly between 0 and 1")
    rng = np.random.default_rng(seed)
    held_groups: set[tuple[str, str]] = set()
    for cat in sorted({it.category for it in items}):
        groups = sorted({it.group for it in items if it.category == cat})
        if len(groups) < 2:
            continue
        n = min(len(groups) - 1, max(1, math.floor(heldout * len(groups) + 0.5)))
        for j in rng.permutation(len(groups))[:n]:
            held_groups.add((cat, groups[j]))
    train = [it for it in items if (it.category, it.group) not in held_groups]
    held = [it for it in items if (it.category, it.group) in held_groups]
    return train, held


def top_k_accuracy(scores: npt.NDArray[np.float64], truth: npt.NDArray[np.int64], k: int) -> float:
    """Share of rows of `scores` (N, K) whose true column `truth` (N,) is among the k highest."""
    if truth.size == 0:
        return 0.0
    order = np.argsort(-scores, axis=1, kind="stable")[:, :k]
    return float((order == truth[:, None]).any(axis=1).mean())
