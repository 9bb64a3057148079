"""A mask-category folder from the simulated cell (`seg2grasp dataset --mask-category`).

The paper's `mask-category` set photographs each product from 72 angles and masks it. Here every object
of the catalogue (`sim.objects`): each YCB item the cell uses and `instances` random instances of each
procedural kind (box, flat box, can, ball, bottle, toy), with random colours as in the heaps, is dropped
alone into the bin `views` times, each time from a new random pose (`SimCell` with `heap=[(spec, 0)]` and
a fresh seed: a random orientation, a random place in the bin, the level's own settling), under that
seed's lighting and with the camera at one of CAMERA_HEIGHTS_M in turn. Each settled view is rendered with
the sensor's noise and masked by its true mask; the crop around the mask (MARGIN_PX) is written as a
masked RGBA image with its depth sidecar and its camera in index.json (`pipeline.classify.dataset`).

Seeds: view v of catalogue entry i uses heap seed `seed x 1_000_000 + i x 1000 + v`, so a run is
reproducible and another `--seed` gives other poses, lights and instances.

Threads: `generate` runs on the caller's thread; with workers > 1 each worker process builds its own cells.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from core.config import CellConfig
from core.errors import UserError
from pipeline.classify.dataset import FORMAT, VERSION, write_masked_image
from sim.objects import (
    YCB_OBJECTS,
    ObjectSpec,
    make_bottle,
    make_box,
    make_compound,
    make_cylinder,
    make_sphere,
    make_ycb,
)

CAMERA_HEIGHTS_M = (0.5, 0.75, 1.0)
"""Views cycle through these camera heights (the paper's cell used 0.5, 1.0 and 1.5 m)."""
MARGIN_PX = 16
"""Pixels of context kept around the mask's bounding box (outside the mask they are blank)."""
MIN_VISIBLE_PX = 200
"""A view whose object shows fewer pixels than this (it bounced out, or hides under the rim) is redrawn."""
MAX_TRIES = 3
"""Redraws of one view before it is left out."""
MASS_KG = (0.1, 0.3)
PROCEDURAL: dict[str, Callable[[np.random.Generator], ObjectSpec]] = {
    "box": lambda rng: make_box(rng, MASS_KG),
    "flat-box": lambda rng: make_box(rng, MASS_KG, flat=True),
    "can": lambda rng: make_cylinder(rng, MASS_KG),
    "ball": lambda rng: make_sphere(rng, MASS_KG),
    "bottle": lambda rng: make_bottle(rng, MASS_KG),
    "toy": lambda rng: make_compound(rng, MASS_KG),
}
"""The procedural kinds of `sim.levels`, by the name their instances get."""


@dataclass(frozen=True)
class Entry:
    """One object of the catalogue."""

    index: int
    key: str
    """Unique name, also the image files' object part: "ycb-003_cracker_box", "can-02"."""
    spec: ObjectSpec


def catalogue(instances: int, seed: int) -> list[Entry]:
    """Every YCB object of the cell and `instances` seeded instances of each procedural kind."""
    rng = np.random.default_rng([seed, 1])
    specs = [(f"ycb-{name}", make_ycb(name, rng, MASS_KG)) for name in YCB_OBJECTS]
    for kind, make in PROCEDURAL.items():
        specs += [(f"{kind}-{k:02d}", make(rng)) for k in range(instances)]
    return [Entry(i, key, spec) for i, (key, spec) in enumerate(specs)]


def render_views(cfg: CellConfig, entry: Entry, views: int, seed: int) -> list[dict[str, Any]]:
    """Render the views of one object; returns one record per view with the crop's arrays and camera."""
    from sim.cell import SimCell

    out: list[dict[str, Any]] = []
    for h_index, height in enumerate(CAMERA_HEIGHTS_M):
        mine = [v for v in range(views) if v % len(CAMERA_HEIGHTS_M) == h_index]
        if not mine:
            continue
        cell = SimCell(cfg, "medium", 0, camera_height=height, heap=[(entry.spec, 0)], time_scale=0.0)
        try:
            for v in mine:
                for attempt in range(MAX_TRIES):
                    heap_seed = seed * 1_000_000 + entry.index * 1000 + v + attempt * 100
                    cell.reset("medium", heap_seed, heap=[(entry.spec, 0)])
                    record = _crop_view(cell.render(), height)
                    if record is not None:
                        record.update(view=v, seed=heap_seed)
                        out.append(record)
                        break
        finally:
            cell.close()
    return out


def _crop_view(frame: Any, height: float) -> dict[str, Any] | None:
    assert frame.gt_masks is not None
    mask = frame.gt_masks == 1
    if np.count_nonzero(mask & frame.valid) < MIN_VISIBLE_PX:
        return None
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    h, w = mask.shape
    r0, r1 = max(int(rows[0]) - MARGIN_PX, 0), min(int(rows[-1]) + 1 + MARGIN_PX, h)
    c0, c1 = max(int(cols[0]) - MARGIN_PX, 0), min(int(cols[-1]) + 1 + MARGIN_PX, w)
    k = frame.intrinsics
    return {
        "color": frame.color[r0:r1, c0:c1],
        "depth": np.where(mask, frame.depth, 0.0)[r0:r1, c0:c1],
        "mask": mask[r0:r1, c0:c1],
        "camera": {
            "intrinsics": {
                "width": c1 - c0,
                "height": r1 - r0,
                "fx": k.fx,
                "fy": k.fy,
                "cx": k.cx - c0,
                "cy": k.cy - r0,
            },
            "T_world_camera": np.asarray(frame.T_world_camera).round(6).tolist(),
            "camera_height_m": height,
            "crop_origin_px": [r0, c0],
            "visible_px": int(np.count_nonzero(mask)),
        },
    }


def _object_views(args: tuple[CellConfig, Entry, int, int, Path]) -> list[tuple[str, dict[str, Any]]]:
    """Render one object's views and write its images under `root`; (relative path, index entry) each."""
    cfg, entry, views, seed, root = args
    written = []
    for rec in render_views(cfg, entry, views, seed):
        rel = f"{entry.spec.category}/{entry.key}__v{rec['view']:02d}.png"
        write_masked_image(root / rel, rec["color"], rec["mask"], rec["depth"])
        info = {
            **rec["camera"],
            "object": entry.key,
            "name": entry.spec.name,
            "ycb": entry.spec.ycb or None,
            "shape": entry.spec.shape,
            "size_m": [round(s, 4) for s in entry.spec.size_m],
            "view": rec["view"],
            "seed": rec["seed"],
        }
        written.append((rel, info))
    return written


def generate(
    cfg: CellConfig,
    out: Path,
    views: int = 72,
    instances: int = 8,
    seed: int = 0,
    workers: int = 1,
    progress: Callable[[int, int], None] | None = None,
    only: tuple[str, ...] = (),
) -> dict[str, Any]:
    """Write the mask-category folder `out` (it must not exist yet; it appears complete or not at all) and
    return its index. `only`: keep the catalogue entries whose key starts with one of these ("can",
    "ycb-013"); empty: all. `progress(done_objects, total_objects)` is called after each object."""
    if views < 1 or instances < 0 or workers < 1:
        raise UserError("--views and --workers must be at least 1, --instances at least 0")
    if out.exists():
        raise UserError(f"--out: {out} already exists (a data set is never overwritten: name a new folder)")
    entries = [e for e in catalogue(instances, seed) if not only or e.key.startswith(only)]
    if not entries:
        raise UserError(f"--only {','.join(only)}: no catalogue object's name starts with that")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    tmp.chmod(0o755)  # mkdtemp's folder is private; the data set is not
    try:
        jobs = [(cfg, e, views, seed, tmp) for e in entries]
        images: dict[str, Any] = {}
        if workers == 1:
            results = map(_object_views, jobs)
            for done, res in enumerate(results, 1):
                images.update(res)
                if progress:
                    progress(done, len(entries))
        else:
            os.environ.setdefault("MUJOCO_GL", "osmesa")
            with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
                for done, res in enumerate(pool.map(_object_views, jobs), 1):
                    images.update(res)
                    if progress:
                        progress(done, len(entries))
        index = {
            "format": FORMAT,
            "version": VERSION,
            "source": "seg2grasp dataset --mask-category",
            "settings": {"views": views, "instances": instances, "seed": seed},
            "categories": sorted({e.spec.category for e in entries}),
            "objects": len(entries),
            "images": dict(sorted(images.items())),
        }
        (tmp / "index.json").write_text(json.dumps(index, indent=1) + "\n")
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return index
