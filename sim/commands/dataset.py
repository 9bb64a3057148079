"""`seg2grasp dataset`: randomised frames with ground truth for training the learned segmenter.

Examples:
    seg2grasp dataset --out data/seg/train --frames 3200 --seed 0 --workers 2
    seg2grasp dataset --out data/seg/val --frames 160 --seed 1000000     # the validation split
    seg2grasp dataset --out data/seg/test --frames 400 --seed 1100000    # the held-out test split
    make segmenter-data                                                   # all three, as the model card says

Each frame is a frame directory (color.png, depth.png, camera.json, masks.png, objects.json) plus scene.json
(the heap's and the view's random draws); manifest.json counts the frames per group. A rerun with the same
--out and --seed adds only the frames that are missing (an interrupted run resumes). Heaps seed S, S+1, ...
give 4 views each; the split is fixed by the seed range (train 0-999999, val 1000000-1099999, test
1100000-1199999; see sim/dataset.py for everything that is randomised).
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out", required=True, help="directory of the dataset (created; resumed when present)"
    )
    parser.add_argument("--frames", type=int, required=True, help="number of frames")
    parser.add_argument("--seed", type=int, default=0, help="first heap seed (its range picks the split)")
    parser.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")


def run(args: argparse.Namespace) -> int:
    from sim.dataset import generate

    doc = generate(args.out, args.frames, args.seed, args.workers)
    groups = ", ".join(f"{k} {v}" for k, v in sorted(doc["groups"].items()))
    print(
        f"{args.out}: {doc['frames']} frames of {doc['heaps']} heaps ({doc['split']} split; {groups}), "
        f"{doc['visible_objects']} visible objects, {doc['generation_s'][-1]:.0f} s"
    )
    return 0
