"""`seg2grasp dataset`: training data from the simulated cell.

Examples:
    seg2grasp dataset --out data/seg/train --frames 3200 --seed 0 --workers 2   # the segmenter's frames
    seg2grasp dataset --out data/seg/val --frames 160 --seed 1000000            # its validation split
    seg2grasp dataset --out data/seg/test --frames 400 --seed 1100000           # its held-out test split
    make segmenter-data                                                          # all three
    seg2grasp dataset --mask-category --out /data/mask-category              # 72 views of every object
    seg2grasp dataset --mask-category --out /tmp/mc --views 12 --instances 2 --seed 1 --workers 2
    seg2grasp dataset --mask-category --out /tmp/cans --views 6 --only can,ycb-002   # a subset

Modes (each one generator module; the options common to all come first):
- `--segmenter` (`sim.dataset`; the default, run when no mode flag is given): randomised heaps for the
  learned segmenter, `--frames N` frame directories (color.png, depth.png, camera.json, masks.png,
  objects.json) plus scene.json (the heap's and the view's random draws) and manifest.json (frames per
  group, settings, run times). A rerun with the same --out and --seed adds only the frames that are missing
  (an interrupted run resumes). Heaps seed S, S+1, ... give 4 views each; the split is fixed by the seed
  range (train 0-999999, val 1000000-1099999, test 1100000-1199999; see sim/dataset.py for everything that
  is randomised).
- `--mask-category` (`sim.mask_category`): the paper's mask-category set, masked images of every object
  of the catalogue, one folder per category, from many poses, lights and camera heights; the input of
  `seg2grasp train-classifier`.

A mode is one entry of MODES: its flag, a function adding its options to its own argument group and the
function that runs it; DEFAULT_MODE runs when no mode flag is given. --mask-category never overwrites its
folder (--out must not exist yet); --segmenter resumes one.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

from core.config import load_config
from core.errors import UserError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out",
        required=True,
        metavar="DIR",
        help="folder to write (segmenter frames: resumed when present; --mask-category: must not exist)",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the whole data set (reproducible)")
    parser.add_argument("--workers", type=int, default=1, help="worker processes")
    parser.add_argument(
        "--config", metavar="CELL_TOML", help="--mask-category: cell configuration file (default: built-in)"
    )
    for flag, (help_text, add_mode_arguments, _run) in MODES.items():
        parser.add_argument(f"--{flag}", action="store_true", help=help_text)
        add_mode_arguments(parser.add_argument_group(f"--{flag}"))


def run(args: argparse.Namespace) -> int:
    chosen = [flag for flag in MODES if getattr(args, flag.replace("-", "_"))]
    if not chosen and DEFAULT_MODE is not None:
        chosen = [DEFAULT_MODE]
    if len(chosen) != 1:
        raise UserError("choose one kind of data set: " + " or ".join(f"--{f}" for f in MODES))
    return MODES[chosen[0]][2](args)


def _segmenter_arguments(group: argparse._ArgumentGroup) -> None:
    group.add_argument("--frames", type=int, default=None, metavar="N", help="number of frames (required)")


def _segmenter(args: argparse.Namespace) -> int:
    if args.frames is None:
        raise UserError(
            "choose one kind of data set: --frames N (the segmenter's frames, the default) or "
            + " or ".join(f"--{f}" for f in MODES if f != "segmenter")
        )
    from sim.dataset import generate

    doc = generate(args.out, args.frames, args.seed, args.workers)
    groups = ", ".join(f"{k} {v}" for k, v in sorted(doc["groups"].items()))
    print(
        f"{args.out}: {doc['frames']} frames of {doc['heaps']} heaps ({doc['split']} split; {groups}), "
        f"{doc['visible_objects']} visible objects, {doc['generation_s'][-1]:.0f} s"
    )
    return 0


def _mask_category_arguments(group: argparse._ArgumentGroup) -> None:
    group.add_argument("--views", type=int, default=72, help="views per object (the paper: 72)")
    group.add_argument("--instances", type=int, default=8, help="random instances per procedural kind")
    group.add_argument(
        "--only",
        default="",
        metavar="PREFIXES",
        help="objects whose name starts with one of these (can,ycb-013)",
    )


def _mask_category(args: argparse.Namespace) -> int:
    from sim.mask_category import generate

    cfg = load_config(args.config)
    t0 = time.perf_counter()
    from tqdm import tqdm

    with tqdm(desc="objects", unit="object", file=sys.stderr) as bar:

        def progress(done: int, total: int) -> None:
            bar.total = total
            bar.update(done - bar.n)

        only = tuple(p for p in args.only.split(",") if p)
        index = generate(
            cfg, Path(args.out), args.views, args.instances, args.seed, args.workers, progress, only
        )
    counts: dict[str, int] = {}
    for rel in index["images"]:
        counts[rel.split("/", 1)[0]] = counts.get(rel.split("/", 1)[0], 0) + 1
    print(
        f"{args.out}: {len(index['images'])} masked views of {index['objects']} objects "
        f"({', '.join(f'{k} {v}' for k, v in sorted(counts.items()))}) in {time.perf_counter() - t0:.0f} s"
    )
    return 0


MODES: dict[
    str,
    tuple[str, Callable[[argparse._ArgumentGroup], None], Callable[[argparse.Namespace], int]],
] = {
    "segmenter": (
        "randomised heaps with true masks for the learned segmenter (the default; needs --frames)",
        _segmenter_arguments,
        _segmenter,
    ),
    "mask-category": (
        "masked images of every catalogue object, one folder per category (train-classifier's input)",
        _mask_category_arguments,
        _mask_category,
    ),
}
"""flag -> (help, add its arguments to its group, run it). A new mode is one more entry."""
DEFAULT_MODE: str | None = "segmenter"
"""The mode run when no mode flag is given: the issue's `seg2grasp dataset --out DIR --frames N --seed S`."""
