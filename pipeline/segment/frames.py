"""Directories of frames with ground truth (`seg2grasp dataset`'s, or any frames with masks.png) and the
segmentation rate of a segmenter over them: used by training, `seg2grasp bench-perception --quality
--data DIR` and the benchmarks. Pure functions of the files: any thread."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from core.config import CellConfig, WorkspaceConfig
from core.errors import UserError
from core.frame import Frame, load_frame
from pipeline.metrics import segmentation_counts


def frame_dirs(data: Path, allow_test: bool = False) -> list[Path]:
    """The complete frame directories under `data` (each has masks.png). Raises UserError for a held-out
    test frame unless `allow_test`, or when there is none."""
    if not data.is_dir():
        raise UserError(f"--data: directory not found: {data}")
    manifest = data / "manifest.json"
    if not allow_test and manifest.is_file() and json.loads(manifest.read_text()).get("split") == "test":
        raise UserError(f"{data} is the held-out test split (manifest.json): it is never trained on")
    dirs = []
    for d in sorted(p for p in data.iterdir() if p.is_dir() and not p.name.startswith(".")):
        if not (d / "masks.png").is_file():
            continue
        scene = d / "scene.json"
        if scene.is_file():
            info = json.loads(scene.read_text())
            if info.get("split") == "test" and not allow_test:
                raise UserError(f"{d} belongs to the held-out test split: it is never trained on")
        elif manifest.is_file():
            continue  # a frame of a dataset still being written (scene.json comes last)
        dirs.append(d)
    if not dirs:
        raise UserError(f"{data} holds no frame with ground truth (masks.png)")
    return dirs


def spread(dirs: list[Path], n: int) -> list[Path]:
    """At most n of the directories, evenly spaced (views of as many heaps as possible)."""
    return dirs[:: max(1, math.ceil(len(dirs) / max(1, n)))][:n]


def frame_workspace(d: Path) -> WorkspaceConfig:
    """The workspace box a dataset frame was made for (its scene.json), else the cell's default."""
    scene = d / "scene.json"
    if scene.is_file():
        ws = json.loads(scene.read_text()).get("workspace")
        if ws:
            return WorkspaceConfig(tuple(ws["min"]), tuple(ws["max"]))  # type: ignore[arg-type]
    return CellConfig().workspace


def frame_group(d: Path) -> str:
    scene = d / "scene.json"
    return json.loads(scene.read_text()).get("group", "all") if scene.is_file() else "all"


def evaluate(
    segment: Callable[[Frame, WorkspaceConfig], npt.NDArray[np.uint16]],
    dirs: list[Path],
    min_area: int,
) -> dict[str, Any]:
    """sr (the paper's rule, pooled per group and overall) of a segmenter over frame directories."""
    per: dict[str, list[int]] = {}
    for d in dirs:
        frame = load_frame(d)
        assert frame.gt_masks is not None
        ids = segment(frame, frame_workspace(d))
        n_s, n_o = segmentation_counts(frame.gt_masks, ids, min_area)
        for g in ("all", frame_group(d)):
            acc = per.setdefault(g, [0, 0])
            acc[0] += n_s
            acc[1] += n_o
    return {
        g: {"sr": round(s / o, 4) if o else None, "segmented": s, "objects": o} for g, (s, o) in per.items()
    }
