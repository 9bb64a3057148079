"""Randomised training frames for the learned segmenter: MuJoCo heaps far beyond the bench's levels.

`generate(out, frames, seed, workers)` writes frame directories (the frame format of `core.frame`, with the
ground truth `masks.png` and `objects.json`) plus a `scene.json` per frame and a `manifest.json`. A heap
(seed `s`) gives `VIEWS_PER_HEAP` frames: frame k of a run started at seed S belongs to heap S + k //
VIEWS_PER_HEAP. Everything is reproducible from the seed on one machine (MuJoCo settles differently on
another CPU, so heaps there differ in detail, not in distribution).

What is randomised per heap (`plan_heap`):
- the bin: one of the cell's three (`sim.scene.BINS`) or one of another size (0.24-0.70 x 0.18-0.50 m,
  walls 0.05-0.20 m), colour and wall style (solid or slatted); 3 % of heaps are empty;
- the objects: 1-50 (three count ranges: sparse, medium, dense), drawn from every shape family of
  `sim.objects` (boxes, flat boxes, cans, balls, bottles, irregular toys, all 32 YCB hulls, novel ones
  included) plus sticks (capsules), bars and pucks; procedural ones scaled 0.6-1.5 x; masses 0.05-1.0 kg;
- colours: random per object, a palette of 1-4 colours shared by the whole heap (touching parts of the same
  colour), or a single colour; dark and white parts; textures (`sim.scene.Texture`: checks, gradients,
  printed-like noise, edge and cross marks) on 0-80 % of the parts, some shiny-looking;
- packing: one layer on a grid (touching neighbours when the bin is full), or 1-3 waves dropped on the
  heap; more parts than a small bin holds gives a wedged, overflowing heap.

And per view (`VIEWS_PER_HEAP` frames of one heap): the camera (height 0.4-1.6 m above the bin floor, tilt
0-30 degrees, any azimuth, yaw about its axis, aim within the bin), the key light and the headlight
(direction, intensity, tint), the colours again (half of the views), the depth sensor (`sim.cell.
SensorModel`: noise 0.5-2.5 x the bench's, holes at edges, on dark and shiny surfaces, speckle), and a partly
emptied heap (up to 3 of the highest parts taken out before the view, as picks would).

Splits by heap seed, fixed: `TRAIN_SEEDS`, `VAL_SEEDS` (validation during training) and `TEST_SEEDS`
(held out: `seg2grasp train-segmenter` refuses a frame from it).

Threads and processes: `generate` runs on the caller's thread and starts `workers` processes; each builds
and closes its own cells.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from core.config import CellConfig
from core.errors import UserError
from sim.levels import make_object
from sim.objects import (
    YCB_OBJECTS,
    ObjectSpec,
    Part,
)
from sim.scene import BINS, BinSpec, Texture

VIEWS_PER_HEAP = 4
"""Frames rendered from one heap (each with its own camera, light, colours, sensor and parts taken out)."""
TRAIN_SEEDS = range(0, 1_000_000)
VAL_SEEDS = range(1_000_000, 1_100_000)
TEST_SEEDS = range(1_100_000, 1_200_000)
"""Heap seeds of the three splits; the test split is never trained on."""
GROUPS = (("empty", 0, 0), ("easy", 1, 12), ("medium", 13, 24), ("hard", 25, 10_000))
"""Frames are grouped by the number of objects in the bin (the bench's levels have 9-10, 19-21, 25-40)."""
KINDS = ("box", "flat", "can", "ball", "bottle", "toy", "ycb", "stick", "bar", "puck")
"""Shape families of the generator: those of `sim.objects`, every YCB hull, and three more."""


def split_of(seed: int) -> str:
    """ "train", "val" or "test" for a heap seed. Raises UserError for a seed outside every split."""
    for name, r in (("train", TRAIN_SEEDS), ("val", VAL_SEEDS), ("test", TEST_SEEDS)):
        if seed in r:
            return name
    raise UserError(f"heap seed {seed} is outside the splits (0 .. {TEST_SEEDS.stop - 1})")


def group_of(objects_in_bin: int) -> str:
    """The frame's group by its object count: empty, easy, medium, hard."""
    return next(name for name, lo, hi in GROUPS if lo <= objects_in_bin <= hi)


@dataclass
class HeapPlan:
    """One randomised heap: what `SimCell` builds."""

    seed: int
    bin: str | BinSpec
    heap: list[tuple[ObjectSpec, int]]
    """Objects with the wave each is dropped in."""
    layout: str
    """"grid" (wave 0 on a grid, one layer; later waves dropped on it) or "drop"."""
    textures: tuple[Texture, ...]
    colour_mode: str
    info: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class ViewPlan:
    """One view of a heap."""

    T_world_camera: tuple[tuple[float, ...], ...]
    height_m: float
    tilt_deg: float
    key_dir: tuple[float, float, float]
    key_diffuse: tuple[float, float, float]
    head_ambient: float
    head_diffuse: float
    recolour: bool
    take_out: int
    sensor: dict[str, Any]


# ---- heaps ------------------------------------------------------------------------------------------------
def _random_bin(rng: np.random.Generator) -> str | BinSpec:
    if rng.random() < 0.55:
        return str(rng.choice(list(BINS)))
    lx = float(rng.uniform(0.24, 0.70))
    ly = float(rng.uniform(0.18, min(0.50, lx)))
    h = float(rng.uniform(0.05, 0.20))
    return BinSpec(
        "random",
        (lx, ly, h),
        float(rng.uniform(0.006, 0.016)),
        (*_colour(rng, "any"), 1.0),
        openings=bool(rng.random() < 0.2),
    )


def _colour(rng: np.random.Generator, mode: str = "any") -> tuple[float, float, float]:
    """An RGB colour in [0, 1]: saturated, pastel, grey, dark or white ("any" mixes them)."""
    kind = (
        mode
        if mode != "any"
        else str(rng.choice(["vivid", "pastel", "grey", "dark", "white"], p=[0.45, 0.2, 0.15, 0.1, 0.1]))
    )
    if kind == "grey":
        return (float(rng.uniform(0.25, 0.75)),) * 3
    if kind == "dark":
        return tuple(float(x) for x in rng.uniform(0.02, 0.14, 3))  # type: ignore[return-value]
    if kind == "white":
        return tuple(float(x) for x in rng.uniform(0.85, 1.0, 3))  # type: ignore[return-value]
    hue = rng.uniform(0, 6)
    sat = rng.uniform(0.55, 1.0) if kind == "vivid" else rng.uniform(0.15, 0.45)
    val = rng.uniform(0.45, 1.0)
    c = np.clip(np.abs((hue + np.array([0.0, 4.0, 2.0])) % 6 - 3) - 1, 0, 1)  # HSV -> RGB
    rgb = val * (1 - sat + sat * c)
    return (float(rgb[0]), float(rgb[1]), float(rgb[2]))


def _textures(rng: np.random.Generator, n: int) -> tuple[Texture, ...]:
    out = []
    for k in range(n):
        builtin = str(rng.choice(["checker", "gradient", "flat"], p=[0.3, 0.3, 0.4]))
        mark = str(rng.choice(["none", "edge", "cross", "random"], p=[0.3, 0.2, 0.15, 0.35]))
        shiny = rng.random() < 0.3
        out.append(
            Texture(
                f"dstex{k}",
                builtin,  # type: ignore[arg-type]
                _colour(rng),
                _colour(rng),
                mark,  # type: ignore[arg-type]
                _colour(rng),
                float(rng.uniform(0.05, 0.6)) if mark == "random" else 0.0,
                int(rng.choice([16, 32, 64, 128])),
                float(rng.uniform(0.3, 1.0)) if shiny else 0.0,
                float(rng.uniform(0.3, 1.0)) if shiny else 0.0,
                float(rng.uniform(0.0, 0.4)) if shiny else 0.0,
            )
        )
    return tuple(out)


def _scaled(spec: ObjectSpec, s: float) -> ObjectSpec:
    """A procedural object scaled by s (its parts' sizes and offsets; meshes keep their size)."""
    if any(p.type == "mesh" for p in spec.parts):
        return spec
    spec.parts = [
        Part(p.type, tuple(x * s for x in p.size), tuple(x * s for x in p.pos), p.quat, p.mesh)  # type: ignore[arg-type]
        for p in spec.parts
    ]
    spec.size_m = tuple(x * s for x in spec.size_m)  # type: ignore[assignment]
    return spec


def _make(kind: str, rng: np.random.Generator, mass: tuple[float, float]) -> ObjectSpec:
    if kind in ("box", "flat", "can", "ball", "bottle", "toy", "ycb"):  # the levels' families, every YCB hull
        return make_object(kind, rng, mass, sorted(YCB_OBJECTS))
    m = float(rng.uniform(*mass))
    if kind == "stick":  # a pen, a tube: a capsule
        r, half = float(rng.uniform(0.007, 0.016)), float(rng.uniform(0.03, 0.08))
        return ObjectSpec(
            "stick",
            "toy",
            "compound",
            m,
            (0, 0, 0, 1),
            [Part("capsule", (r, half))],
            (2 * r, 2 * r, 2 * (half + r)),
        )
    if kind == "bar":  # a long thin box
        ext = (
            float(rng.uniform(0.10, 0.20)),
            float(rng.uniform(0.02, 0.045)),
            float(rng.uniform(0.015, 0.04)),
        )
        return ObjectSpec("bar", "box", "box", m, (0, 0, 0, 1), [Part("box", tuple(e / 2 for e in ext))], ext)
    if kind == "puck":  # a short wide cylinder
        r, h = float(rng.uniform(0.03, 0.07)), float(rng.uniform(0.008, 0.025))
        return ObjectSpec(
            "puck", "can", "cylinder", m, (0, 0, 0, 1), [Part("cylinder", (r, h / 2))], (2 * r, 2 * r, h)
        )
    raise ValueError(f"unknown object kind {kind!r}")


def plan_heap(seed: int) -> HeapPlan:
    """The randomised heap of `seed` (see the module docstring), reproducible."""
    rng = np.random.default_rng([seed, 0x5E6])
    bin_ = _random_bin(rng)
    u = rng.random()
    if u < 0.03:
        n = 0
    elif u < 0.30:
        n = int(rng.integers(1, 13))
    elif u < 0.62:
        n = int(rng.integers(13, 25))
    else:
        n = int(rng.integers(25, 51))
    mix = rng.dirichlet(np.full(len(KINDS), 0.7))
    colour_mode = str(rng.choice(["random", "palette", "single"], p=[0.55, 0.35, 0.10]))
    palette = (
        [_colour(rng) for _ in range(int(rng.integers(1, 5)))] if colour_mode == "palette" else [_colour(rng)]
    )
    textures = _textures(rng, 8)
    textured = float(rng.uniform(0.0, 0.8)) if rng.random() < 0.6 else 0.0
    layout = "grid" if (n <= 30 and rng.random() < 0.35) else "drop"
    waves = int(rng.integers(1, 4))
    grid_share = float(rng.uniform(0.6, 1.0)) if layout == "grid" else 0.0
    mass_hi = float(rng.uniform(0.2, 1.0))
    heap: list[tuple[ObjectSpec, int]] = []
    for i in range(n):
        kind = KINDS[int(rng.choice(len(KINDS), p=mix))]
        spec = _make(kind, rng, (0.05, mass_hi))
        if kind not in ("ycb",):
            spec = _scaled(spec, float(rng.uniform(0.6, 1.5)))
        if colour_mode == "random":
            rgb = _colour(rng)
        else:
            rgb = palette[int(rng.integers(len(palette)))]
        spec.rgba = (*rgb, 1.0)
        if rng.random() < textured:
            spec.material = textures[int(rng.integers(len(textures)))].name
        if layout == "grid":
            wave = 0 if i < round(grid_share * n) else 1
        else:
            wave = min(waves - 1, i * waves // max(1, n))
        heap.append((spec, wave))
    info = {
        "objects_planned": n,
        "bin": bin_ if isinstance(bin_, str) else {"inner_m": list(bin_.inner), "openings": bin_.openings},
        "layout": layout,
        "waves": 2 if layout == "grid" and grid_share < 1 else (1 if layout == "grid" else waves),
        "colour_mode": colour_mode,
        "textured_share": round(textured, 3),
        "kinds": {k: round(float(p), 3) for k, p in zip(KINDS, mix, strict=True)},
    }
    return HeapPlan(seed, bin_, heap, layout, textures, colour_mode, info)


# ---- views ------------------------------------------------------------------------------------------------
def look_at(position: npt.ArrayLike, target: npt.ArrayLike, yaw: float) -> npt.NDArray[np.float64]:
    """T_world_camera (OpenCV axes) of a camera at `position` looking at `target`, turned by `yaw` (rad)
    about its optical axis from "image x along world x" (or world y when looking along x), 4x4."""
    p, t = np.asarray(position, float), np.asarray(target, float)
    z = (t - p) / np.linalg.norm(t - p)
    ref = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = ref - z * (ref @ z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = math.cos(yaw), math.sin(yaw)
    x, y = c * x + s * y, -s * x + c * y
    out = np.eye(4)
    out[:3, :3] = np.column_stack([x, y, z])
    out[:3, 3] = p
    return out


def plan_view(rng: np.random.Generator, bin_inner: tuple[float, float, float], view: int) -> ViewPlan:
    """A random camera, light, sensor and partial emptying for one view of a heap in a bin of `bin_inner`."""
    lx, ly, _ = bin_inner
    if rng.random() < 0.25:  # the cell's own camera: straight down over the bin's centre
        h = float(rng.choice([0.5, 0.5, 1.0, 1.5])) + float(rng.normal(0, 0.02))
        tilt, azimuth, yaw = 0.0, 0.0, 0.0
        target = np.zeros(3)
    else:
        h = float(rng.uniform(0.4, 1.6))
        tilt = float(rng.uniform(0, 30)) if rng.random() < 0.7 else 0.0
        azimuth = float(rng.uniform(0, 2 * math.pi))
        yaw = float(rng.uniform(0, 2 * math.pi)) if rng.random() < 0.5 else 0.0
        target = np.array([rng.uniform(-0.25, 0.25) * lx, rng.uniform(-0.25, 0.25) * ly, 0.0])
    a = math.radians(tilt)
    pos = target + np.array([h * math.tan(a) * math.cos(azimuth), h * math.tan(a) * math.sin(azimuth), h])
    if tilt == 0.0:
        t = np.eye(4)
        t[:3, :3] = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
        c, s = math.cos(yaw), math.sin(yaw)
        t[:3, :3] = t[:3, :3] @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        t[:3, 3] = pos
    else:
        t = look_at(pos, target, yaw)
    key_dir = (float(rng.uniform(-0.6, 0.6)), float(rng.uniform(-0.6, 0.6)), -1.0)
    tint = rng.uniform(0.85, 1.0, 3)
    key = tuple(float(x) for x in float(rng.uniform(0.2, 0.9)) * tint)
    if rng.random() < 0.3:
        sensor: dict[str, Any] = {}
    else:
        f = float(rng.uniform(0.5, 2.5))
        sensor = {
            "sigma_a": 0.0006 * f,
            "sigma_b": 0.0025 * f,
            "edge_window_px": int(rng.choice([3, 3, 5])),
            "edge_drop_p": float(rng.uniform(0.2, 0.9)),
            "dark_drop_p": float(rng.uniform(0.3, 0.95)),
            "dark_luma": float(rng.uniform(15, 45)),
            "bright_drop_p": float(rng.uniform(0.0, 0.8)),
            "speckle_p": float(rng.uniform(0.0, 0.03)),
            "gain": (float(rng.uniform(0.65, 0.95)), float(rng.uniform(1.05, 1.35))),
            "tint": float(rng.uniform(0.02, 0.12)),
            "pixel_sigma": float(rng.uniform(1.0, 5.0)),
        }
    return ViewPlan(
        tuple(tuple(float(x) for x in row) for row in t),
        round(h, 4),
        round(tilt, 2),
        key_dir,
        key,  # type: ignore[arg-type]
        float(rng.uniform(0.1, 0.5)),
        float(rng.uniform(0.1, 0.45)),
        bool(view > 0 and rng.random() < 0.5),
        int(rng.integers(0, 4)) if view > 0 else 0,
        sensor,
    )


def _apply_view(cell: Any, plan: HeapPlan, view: ViewPlan, rng: np.random.Generator) -> None:
    """Set the view's camera, lights and (when `recolour`) new object colours and materials on `cell`."""
    import mujoco

    cell.set_camera_pose(np.array(view.T_world_camera))
    with cell.lock:
        m = cell.m
        key = m.light("key").id
        m.light_dir[key] = view.key_dir
        m.light_diffuse[key] = view.key_diffuse
        m.vis.headlight.ambient[:] = view.head_ambient
        m.vis.headlight.diffuse[:] = view.head_diffuse
        if view.recolour:
            mats = [m.material(t.name).id for t in plan.textures]
            textured = float(rng.uniform(0.0, 0.8))
            single = _colour(rng) if rng.random() < 0.3 else None
            for i in range(len(plan.heap)):
                body = int(cell.obj_body[i])
                rgba = (*(single or _colour(rng)), 1.0)
                mat = mats[int(rng.integers(len(mats)))] if rng.random() < textured else -1
                for g in range(m.body_geomadr[body], m.body_geomadr[body] + m.body_geomnum[body]):
                    m.geom_rgba[g] = rgba
                    m.geom_matid[g] = mat
        mujoco.mj_forward(m, cell.d)


def _highest(cell: Any, k: int, rng: np.random.Generator) -> list[int]:
    """Up to k object ids among the five highest in the bin (what a pick would take next)."""
    ids = cell.remaining_objects()
    if not ids or k <= 0:
        return []
    z = np.array([cell.d.xpos[cell.obj_body[i - 1], 2] for i in ids])
    top = [ids[j] for j in np.argsort(-z)[:5]]
    return [int(x) for x in rng.choice(top, size=min(k, len(top)), replace=False)]


def frame_name(index: int) -> str:
    return f"frame_{index:06d}"


def _heap_job(args: tuple[str, int, list[int], int]) -> list[tuple[int, dict[str, Any]]]:
    """Worker: build heap `seed` and write the views whose frame indices are listed (the others of the heap
    exist already). Returns (frame index, scene info) for every frame written."""
    out_dir, seed, wanted, first_index = args
    os.environ.setdefault("MUJOCO_GL", "osmesa")
    from core.frame import save_frame
    from sim.cell import SensorModel, SimCell

    plan = plan_heap(seed)
    cfg = CellConfig()
    level = "easy" if plan.layout == "grid" else "medium"
    t0 = time.perf_counter()
    cell = SimCell(cfg, level, seed, plan.bin, heap=plan.heap, time_scale=0.0, textures=plan.textures)
    build_s = time.perf_counter() - t0
    rng = np.random.default_rng([seed, 0x71E])
    inner = cell.workspace()
    written = []
    try:
        for view in range(VIEWS_PER_HEAP):
            vp = plan_view(rng, (inner.max[0] * 2, inner.max[1] * 2, 0.0), view)
            if vp.take_out:
                cell.take_out(_highest(cell, vp.take_out, rng))
            _apply_view(cell, plan, vp, rng)
            index = first_index + view
            if index not in wanted:
                continue
            frame = cell.render(noise=True, sensor=SensorModel(**vp.sensor))
            dest = Path(out_dir) / frame_name(index)
            save_frame(frame, dest)
            n_bin = len(cell.remaining_objects())
            info = {
                "heap_seed": seed,
                "view": view,
                "split": split_of(seed),
                "group": group_of(n_bin),
                "objects_in_bin": n_bin,
                "visible": len(frame.gt_objects or {}),
                "camera": {"height_m": vp.height_m, "tilt_deg": vp.tilt_deg},
                "workspace": {"min": list(inner.min), "max": list(inner.max)},
                "take_out": vp.take_out,
                "recolour": vp.recolour,
                "sensor": vp.sensor or "bench",
                "heap": plan.info,
                "build_s": round(build_s, 2),
            }
            tmp = dest / ".scene.json.tmp"
            tmp.write_text(json.dumps(info, indent=1))
            os.replace(tmp, dest / "scene.json")  # written last: marks the frame complete
            written.append((index, info))
    finally:
        cell.close()
    return written


def _settings() -> dict[str, Any]:
    return {
        "views_per_heap": VIEWS_PER_HEAP,
        "kinds": list(KINDS),
        "ycb_items": len(YCB_OBJECTS),
        "objects": "0 (3 %), 1-12 (27 %), 13-24 (32 %), 25-50 (38 %)",
        "bins": "yellow / basket / white (55 %) or random 0.24-0.70 x 0.18-0.50 m, walls 0.05-0.20 m",
        "camera": "height 0.4-1.6 m, tilt 0-30 deg (25 % straight down at 0.5 / 1.0 / 1.5 m)",
        "splits": {
            "train": [TRAIN_SEEDS.start, TRAIN_SEEDS.stop - 1],
            "val": [VAL_SEEDS.start, VAL_SEEDS.stop - 1],
            "test": [TEST_SEEDS.start, TEST_SEEDS.stop - 1],
        },
    }


def generate(
    out: str | Path, frames: int, seed: int, workers: int = 1, progress: bool = True
) -> dict[str, Any]:
    """Write `frames` frames (heaps seed, seed + 1, ...) under `out`, skipping frames already complete (a
    rerun adds what is missing), then the manifest; returns the manifest. Caller's thread; starts
    `workers` processes."""
    from tqdm import tqdm

    if frames < 1:
        raise UserError("--frames must be at least 1")
    if workers < 1:
        raise UserError("--workers must be at least 1")
    heaps = math.ceil(frames / VIEWS_PER_HEAP)
    first, last = split_of(seed), split_of(seed + heaps - 1)
    if first != last:
        raise UserError(f"heap seeds {seed}..{seed + heaps - 1} cross from the {first} into the {last} split")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    manifest_path = out / "manifest.json"
    if manifest_path.is_file():
        old = json.loads(manifest_path.read_text())
        if old.get("seed") != seed:
            raise UserError(f"{out} holds frames of seed {old.get('seed')}, not {seed}: use another --out")
    jobs = []
    done = 0
    for h in range(heaps):
        indices = [h * VIEWS_PER_HEAP + v for v in range(VIEWS_PER_HEAP) if h * VIEWS_PER_HEAP + v < frames]
        missing = [i for i in indices if not (out / frame_name(i) / "scene.json").is_file()]
        done += len(indices) - len(missing)
        if missing:
            jobs.append((str(out), seed + h, missing, h * VIEWS_PER_HEAP))
    t0 = time.perf_counter()
    _write_manifest(out, seed, frames, split_of(seed), generation_s=None)
    bar = tqdm(
        total=frames,
        initial=done,
        desc=f"dataset {out.name}",
        unit="frame",
        file=sys.stderr,
        disable=not progress,
    )
    try:
        if workers == 1:
            for job in jobs:
                bar.update(len(_heap_job(job)))
        else:
            ctx = multiprocessing.get_context("spawn")  # no MuJoCo or OSMesa state crosses a fork
            with ctx.Pool(workers) as pool:
                for written in pool.imap_unordered(_heap_job, jobs):
                    bar.update(len(written))
    finally:
        bar.close()
    return _write_manifest(out, seed, frames, split_of(seed), generation_s=time.perf_counter() - t0)


def _write_manifest(
    out: Path, seed: int, frames: int, split: str, generation_s: float | None
) -> dict[str, Any]:
    """Count the complete frames under `out` and (re)write manifest.json."""
    groups: dict[str, int] = {}
    objects = visible = complete = 0
    heaps = set()
    for d in sorted(out.glob("frame_*")):
        p = d / "scene.json"
        if not p.is_file():
            continue
        info = json.loads(p.read_text())
        complete += 1
        heaps.add(info["heap_seed"])
        groups[info["group"]] = groups.get(info["group"], 0) + 1
        objects += info["objects_in_bin"]
        visible += info["visible"]
    old = json.loads((out / "manifest.json").read_text()) if (out / "manifest.json").is_file() else {}
    runs = old.get("generation_s", [])
    if generation_s is not None:
        runs = [*runs, round(generation_s, 1)]
    doc = {
        "version": 1,
        "seed": seed,
        "split": split,
        "frames_requested": frames,
        "frames": complete,
        "heaps": len(heaps),
        "groups": groups,
        "objects_in_bin": objects,
        "visible_objects": visible,
        "generation_s": runs,
        "generator": _settings(),
    }
    tmp = out / ".manifest.json.tmp"
    tmp.write_text(json.dumps(doc, indent=1))
    os.replace(tmp, out / "manifest.json")
    return doc
