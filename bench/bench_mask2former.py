"""Time the mask2former segmenter at full size on this machine (random weights: no download).

    .venv/bin/python -m bench.bench_mask2former              # Swin-T backbone, 640x576 fused input
    .venv/bin/python -m bench.bench_mask2former --repeats 3 --device cuda

Builds a Mask2Former with the architecture of the published Swin-T instance checkpoints (random weights,
100 queries, one "object" class), saves it with `save_pretrained`, loads it through `make_segmenter`
(the application's path) and times `segment` on a 640x576 frame. Prints the median over the repeats.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from transformers import Mask2FormerConfig, Mask2FormerForUniversalSegmentation, SwinConfig

from core.config import CellConfig, SegmentationConfig
from core.frame import Frame, Intrinsics
from pipeline.segment import make_segmenter


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()
    backbone = SwinConfig(
        embed_dim=96,
        depths=[2, 2, 6, 2],
        num_heads=[3, 6, 12, 24],
        window_size=7,
        out_features=["stage1", "stage2", "stage3", "stage4"],
    )
    model = Mask2FormerForUniversalSegmentation(
        Mask2FormerConfig(backbone_config=backbone, num_queries=100, num_labels=1)
    )
    h, w = 576, 640
    rng = np.random.default_rng(0)
    frame = Frame(
        rng.integers(0, 256, (h, w, 3), dtype=np.uint8),
        rng.uniform(0.5, 0.6, (h, w)).astype(np.float32),
        Intrinsics(w, h, 500.0, 500.0, w / 2, h / 2),
    )
    fused = (frame.color / 255.0).astype(np.float32)
    valid = np.ones((h, w), bool)
    with tempfile.TemporaryDirectory() as d:
        model.save_pretrained(Path(d))
        cfg = CellConfig(
            segmentation=SegmentationConfig(
                backend="mask2former", mask2former_checkpoint=d, device=args.device
            )
        )
        t0 = time.perf_counter()
        seg = make_segmenter(cfg)
        print(
            f"Mask2Former Swin-T: load {1000 * (time.perf_counter() - t0):.0f} ms, "
            f"{sum(p.numel() for p in seg.model.parameters()) / 1e6:.1f} M parameters, "
            f"torch threads {torch.get_num_threads()}"
        )
        seg.segment(frame, fused, valid, valid)  # warm-up
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            seg.segment(frame, fused, valid, valid)
            times.append(1000 * (time.perf_counter() - t0))
        print(f"segment 640x576: median {statistics.median(times):.0f} ms over {args.repeats} runs")


if __name__ == "__main__":
    main()
