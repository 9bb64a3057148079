"""`seg2grasp train-segmenter`: train the learned segmenter (or the paper's Mask2Former) on simulated frames.

Examples:
    seg2grasp train-segmenter --data data/seg/train --val data/seg/val --out models/segmenter
    seg2grasp train-segmenter --data data/seg/train --val data/seg/val --out /tmp/depth --channels depth
    seg2grasp train-segmenter --arch mask2former --data data/seg/train --val data/seg/val --out /tmp/m2f \\
        --m2f-size small --epochs 1 --device cuda
    make segmenter                       # the shipped model: data, then training (docs/models.md)

The U-Net (`--arch unet`, the `learned` backend) writes MODEL_DIR/model.pt after every epoch; Mask2Former
writes a save_pretrained directory (config.json, model.safetensors, preprocessor_config.json) that the
`mask2former` backend loads. Both write checkpoint.pt (a rerun with the same --out resumes), train.log,
history.json and curve.png (training loss, validation sr). A progress bar goes to stderr. Frames of the
held-out test split are refused.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from core.errors import UserError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, help="training frames (seg2grasp dataset)")
    parser.add_argument(
        "--out", required=True, help="model directory (created; resumed when it holds a checkpoint)"
    )
    parser.add_argument("--val", default=None, help="validation frames: the sr after every epoch")
    parser.add_argument("--arch", choices=("unet", "mask2former"), default="unet")
    parser.add_argument("--device", default="cpu", help="torch device: cpu (default) or cuda")
    parser.add_argument("--epochs", type=int, default=None, help="epochs (unet 12, mask2former 5)")
    parser.add_argument("--batch", type=int, default=None, help="batch size (unet 8, mask2former 4)")
    parser.add_argument("--lr", type=float, default=None, help="learning rate (unet 2e-3, mask2former 1e-4)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (default: torch's)")
    parser.add_argument("--val-frames", type=int, default=80, help="validation frames used per epoch")
    parser.add_argument("--max-steps", type=int, default=0, help="stop after this many steps (resumable)")
    parser.add_argument("--crop", type=int, default=224, help="unet: training crop, network pixels")
    parser.add_argument("--ppm", type=float, default=600.0, help="unet: network pixels per metre")
    parser.add_argument("--channels", default="rgbd", help="unet: input channels, rgbd or depth")
    parser.add_argument("--grouping", default="offsets", help="unet: offsets, watershed or boundary")
    parser.add_argument(
        "--init",
        default="",
        metavar="MODEL_PT",
        help="unet: start from this model file's weights (a warm restart; same widths and channels)",
    )
    parser.add_argument(
        "--calibrate",
        action="store_true",
        help="unet: only choose the heat threshold of OUT/model.pt on --val (--val-frames) and write it in",
    )
    parser.add_argument("--m2f-size", default="small", help="mask2former: tiny, small or swin-t")
    parser.add_argument("--image", default="288x320", help="mask2former: network input HxW (default 288x320)")


def run(args: argparse.Namespace) -> int:
    data, out = Path(args.data), Path(args.out)
    val = Path(args.val) if args.val else None
    common = dict(seed=args.seed, val_frames=args.val_frames, device=args.device, threads=args.threads)
    if args.calibrate:
        from pipeline.segment.training import calibrate_model

        if val is None:
            raise UserError("--calibrate needs --val")
        doc = calibrate_model(out / "model.pt", val, args.val_frames)
        print(f"{out / 'model.pt'}: heat threshold {doc['heat_threshold']} ({doc['sr_all']})")
        return 0
    if args.arch == "mask2former":
        from pipeline.segment.m2f_training import M2FSettings, train_mask2former

        try:
            hh, ww = (int(v) for v in args.image.lower().split("x"))
        except ValueError:
            raise UserError(f"--image {args.image}: expected HxW, e.g. 288x320") from None
        settings = M2FSettings(
            epochs=args.epochs or 5,
            batch=args.batch or 4,
            lr=args.lr or 1e-4,
            size=args.m2f_size,
            image=(hh, ww),
            **common,
        )
        record = train_mask2former(data, out, settings, val, max_steps=args.max_steps)
    else:
        from pipeline.segment.training import TrainSettings, train

        settings = TrainSettings(
            epochs=args.epochs or 12,
            batch=args.batch or 8,
            lr=args.lr or 2e-3,
            crop=args.crop,
            ppm=args.ppm,
            channels=args.channels,
            grouping=args.grouping,
            init=args.init,
            **common,
        )
        record = train(data, out, settings, val, max_steps=args.max_steps)
    print(f"{out}: {record}")
    return 0
