"""`seg2grasp train-classifier`: tune Mask-CLIP on a mask-category folder (paper: Fine-Tuning Mask-CLIP).

Examples:
    seg2grasp train-classifier --data /data/mask-category --out models/prompts.safetensors --config cell.toml
    seg2grasp train-classifier --data DIR --out models/prompts.safetensors --prompt-depth 12 --epochs 5
    seg2grasp train-classifier --data DIR --out models/clip-full.pt --full --device cuda --lr 5e-6

The model is the configuration's `classification.clip_model` with `clip_checkpoint` (a local file or a
pretrained tag in `clip_cache_dir`; nothing is downloaded). DIR holds one folder of masked images per
category (`pipeline.classify.dataset`; `seg2grasp dataset --mask-category` makes one from the simulated
cell). A seeded share of each category's objects is held out (--heldout); top-1 and top-3 on them are
printed before and after training and written, with the loss of every epoch, to --metrics (default: FILE
with the suffix .json).

Without --full, OVSeg's mask prompt tuning: CLIP frozen, FILE is the prompts file to name as
`classification.mask_prompts`. With --full, the image tower is fine-tuned and FILE is a whole open_clip
state dict to name as `classification.clip_checkpoint`.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from core.errors import UserError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, metavar="DIR", help="mask-category folder")
    parser.add_argument("--out", required=True, metavar="FILE", help="the tuned prompts (or, --full, model)")
    parser.add_argument("--epochs", type=int, default=5, help="passes over the training images (default 5)")
    parser.add_argument("--device", default=None, help="torch device (default: classification.device)")
    parser.add_argument("--full", action="store_true", help="fine-tune the whole image tower, no prompts")
    parser.add_argument("--config", metavar="CELL_TOML", help="cell configuration file (default: built-in)")
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--lr", type=float, default=None, help="learning rate (default 0.01; --full 1e-5)")
    parser.add_argument(
        "--prompt-depth", type=int, default=1, help="prompt sets: 1 at the input; N: at the first N blocks"
    )
    parser.add_argument(
        "--heldout", type=float, default=0.1, help="share of each category's objects held out"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the split, the init and the order")
    parser.add_argument("--metrics", metavar="JSON", default=None, help="where the metrics go")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from core.config import Category, load_config
    from pipeline.classify.clip import load_clip
    from pipeline.classify.dataset import read_folder, split
    from pipeline.classify.train import TrainSettings, save, train

    if args.epochs < 1:
        raise UserError("--epochs must be at least 1")
    if args.batch_size < 1:
        raise UserError("--batch-size must be at least 1")
    if args.prompt_depth < 1:
        raise UserError("--prompt-depth must be at least 1")
    if args.lr is not None and not args.lr > 0:
        raise UserError("--lr must be positive")
    out = Path(args.out)
    metrics = Path(args.metrics) if args.metrics else out.with_suffix(".json")
    if out.is_dir():
        raise UserError(f"--out: {out} is a directory")
    cfg = load_config(args.config)
    if args.device is not None:
        cfg.classification.device = args.device
    names, items = read_folder(Path(args.data))
    train_items, heldout = split(items, args.heldout, args.seed)
    if not heldout:
        raise UserError(f"--data: no category of {args.data} has two objects to hold one out")
    known = {c.name: c for c in cfg.vocabulary.categories}
    categories = [known.get(n, Category(n)) for n in names]
    clip = load_clip(cfg, with_prompts=False)
    print(
        f"{clip.name}: {len(names)} categories, {len(train_items)} training images, {len(heldout)} held out "
        f"({len({(i.category, i.group) for i in heldout})} objects), "
        + ("fine-tuning the image tower" if args.full else f"mask prompts of depth {args.prompt_depth}")
    )
    settings = TrainSettings(
        epochs=args.epochs,
        batch_size=args.batch_size,
        lr=args.lr,
        prompt_depth=args.prompt_depth,
        full=args.full,
        seed=args.seed,
    )
    report = train(clip, categories, train_items, heldout, settings, progress=not args.quiet)
    save(clip, out, args.full)
    doc = {**report.to_json(), "data": str(args.data), "out": str(out)}
    metrics.parent.mkdir(parents=True, exist_ok=True)
    metrics.write_text(json.dumps(doc, indent=1) + "\n")
    b, a = report.before, report.after
    print(f"held out, before: top-1 {b['top1']:.3f}, top-3 {b['top3']:.3f}")
    print(f"held out, after:  top-1 {a['top1']:.3f}, top-3 {a['top3']:.3f}")
    print(f"loss per epoch: {', '.join(f'{x:.3f}' for x in report.epoch_loss)} ({report.seconds:.0f} s)")
    print(f"wrote {out} and {metrics}")
    return 0
