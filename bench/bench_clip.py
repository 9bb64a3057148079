"""Time CLIP classification of object crop batches on this machine (random weights: no download).

    .venv/bin/python -m bench.bench_clip                 # ViT-B-32, batches of 1, 8 and 20 objects
    .venv/bin/python -m bench.bench_clip --model ViT-B-16 --batches 20 --repeats 5
    .venv/bin/python -m bench.bench_clip --prompt-depth 12          # with mask prompts (deep: 12 sets)

Builds the model with random weights, saves its state dict to a temporary file and loads it through
`make_classifier` (the application's path), then times `classify` on a 640x576 frame with N square objects:
Mask-CLIP crops, one image-tower batch, cached text embeddings. Prints the median over the repeats.
`--prompt-depth N` adds random mask prompts of depth N (`classification.mask_prompts`) to time the hooks.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import open_clip
import torch

from core.config import CellConfig, ClassificationConfig
from core.frame import Frame, Intrinsics
from pipeline.classify import make_classifier
from pipeline.classify.mask_prompts import MaskPrompts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="ViT-B-32")
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 8, 20])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--prompt-depth", type=int, default=0, help="mask prompt sets (0: none)")
    args = ap.parse_args()

    h, w = 576, 640
    rng = np.random.default_rng(0)
    color = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    frame = Frame(color, np.full((h, w), 0.6, np.float32), Intrinsics(w, h, 500.0, 500.0, w / 2, h / 2))
    with tempfile.TemporaryDirectory() as d:
        ckpt = Path(d) / "random.pt"
        model = open_clip.create_model(args.model)
        torch.save(model.state_dict(), ckpt)
        prompts = ""
        if args.prompt_depth:
            prompts = str(Path(d) / "prompts.safetensors")
            size, patch = model.visual.image_size[0], model.visual.patch_size[0]
            MaskPrompts.for_model(model.visual, args.prompt_depth).save(
                Path(prompts), args.model, size, patch
            )
        cfg = CellConfig(
            classification=ClassificationConfig(
                backend="clip",
                clip_model=args.model,
                clip_checkpoint=str(ckpt),
                device=args.device,
                mask_prompts=prompts,
            )
        )
        t0 = time.perf_counter()
        clf = make_classifier(cfg)
        print(
            f"{args.model}: load {1000 * (time.perf_counter() - t0):.0f} ms, "
            f"torch threads {torch.get_num_threads()}"
        )
        t0 = time.perf_counter()
        clf.text_embeddings()
        print(
            f"text embeddings for {len(cfg.vocabulary.categories)} categories: "
            f"{1000 * (time.perf_counter() - t0):.0f} ms (once per vocabulary)"
        )
        pts = frame.points_camera()
        for n in args.batches:
            masks = []
            for i in range(n):
                m = np.zeros((h, w), bool)
                r, c = divmod(i, 5)
                m[20 + 110 * r : 100 + 110 * r, 20 + 120 * c : 110 + 120 * c] = True
                masks.append(m)
            clf.classify(frame, masks, pts)  # warm-up
            times = []
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                clf.classify(frame, masks, pts)
                times.append(1000 * (time.perf_counter() - t0))
            med = statistics.median(times)
            print(f"batch of {n:2d} objects: median {med:7.1f} ms ({med / n:6.1f} ms per object)")


if __name__ == "__main__":
    main()
