"""Tuning Mask-CLIP on a mask-category folder (`seg2grasp train-classifier`; paper: Fine-Tuning Mask-CLIP).

Objective, as the classifier scores: each image goes through `mask_clip_input` (the crop with the mean
fill) and the image tower; its logits are `logit_scale.exp()` x the cosine similarity to each category's
text embedding (its prompt templates, from the cell's vocabulary when a folder's name is a category there,
else "a photo of a {}."); the loss is the cross-entropy of the true category. The text embeddings are
computed once: the text tower stays frozen.

- default, OVSeg's mask prompt tuning: CLIP frozen (`lock_image_tower(0)`, `lock_text_tower()`); only
  fresh mask prompts (`MaskPrompts`, depth `prompt_depth`) learn, with AdamW, weight decay 0 (OVSeg: lr 0.05
  for batch 128). The output is the prompts file (`classification.mask_prompts`).
- `full`: the paper's fine-tuning of the whole image tower (AdamW, weight decay 0.1); no prompts. The output
  is a complete open_clip state dict (`classification.clip_checkpoint`).

The held-out split is by object (`pipeline.classify.dataset.split`); top-1 and top-3 on it are measured
before training (the starting model: plain CLIP on the masked crop) and after every epoch.

Threads: the caller's thread only (torch uses its own intra-op threads).
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from core.config import Category
from pipeline.classify.clip import ClipModel, prompts_for
from pipeline.classify.dataset import MaskImage, top_k_accuracy
from pipeline.classify.mask_prompts import MaskPrompts


@dataclass
class TrainSettings:
    epochs: int = 5
    batch_size: int = 32
    lr: float | None = None
    """None: 0.01 for prompts, 1e-5 for the full image tower."""
    prompt_depth: int = 1
    """Prompt sets: 1, at the input only; up to the number of blocks, one per block (deep prompts)."""
    full: bool = False
    seed: int = 0


@dataclass
class TrainReport:
    """What `train` measured; `to_json` is the metrics file."""

    model: str
    categories: list[str]
    train_images: int
    heldout_images: int
    heldout_objects: int
    mode: str
    settings: dict[str, Any]
    before: dict[str, float]
    after: dict[str, float] = field(default_factory=dict)
    epoch_loss: list[float] = field(default_factory=list)
    epoch_heldout: list[dict[str, float]] = field(default_factory=list)
    first_batch_loss: float = math.nan
    seconds: float = 0.0

    def to_json(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def _batches(clip: ClipModel, items: list[MaskImage], size: int) -> Any:
    """(images, coverage, item indices) batches in the given order, loaded from disk as needed."""
    import torch

    for start in range(0, len(items), size):
        chunk = items[start : start + size]
        pairs = [it.load() for it in chunk]
        tensors = [clip.image_batch(rgb, [mask]) for rgb, mask in pairs]
        yield (
            torch.cat([t[0] for t in tensors]),
            torch.cat([t[1] for t in tensors]),
            list(range(start, start + len(chunk))),
        )


def evaluate(
    clip: ClipModel, text: Any, items: list[MaskImage], labels: list[int], batch_size: int = 64
) -> dict[str, float]:
    """Top-1 and top-3 accuracy of `clip` on `items` against the category text embeddings `text` (K, D)."""
    import torch

    scores = []
    with torch.inference_mode():
        for batch, coverage, _ in _batches(clip, items, batch_size):
            scores.append((clip.encode_images(batch, coverage) @ text.T).cpu().numpy())
    s = np.concatenate(scores) if scores else np.zeros((0, text.shape[0]))
    truth = np.asarray(labels, np.int64)
    return {
        "top1": round(top_k_accuracy(s, truth, 1), 4),
        "top3": round(top_k_accuracy(s, truth, 3), 4),
        "images": int(truth.size),
    }


def train(
    clip: ClipModel,
    categories: list[Category],
    train_items: list[MaskImage],
    heldout: list[MaskImage],
    settings: TrainSettings,
    progress: bool = True,
) -> TrainReport:
    """Tune `clip` in place (its prompts, or with `settings.full` its image tower); see the module
    docstring. The caller saves the result (`save`)."""
    import torch
    from tqdm import tqdm

    torch.manual_seed(settings.seed)
    names = [c.name for c in categories]
    index = {n: i for i, n in enumerate(names)}
    y_train = [index[it.category] for it in train_items]
    y_held = [index[it.category] for it in heldout]
    model = clip.model
    model.eval()  # no dropout anywhere; LayerNorm has no running statistics
    model.lock_image_tower(unlocked_groups=0)
    model.lock_text_tower()
    for p in model.parameters():
        p.requires_grad_(False)
    text = clip.encode_texts([prompts_for(c) for c in categories]).clone()
    scale = float(model.logit_scale.exp())

    report = TrainReport(
        clip.name,
        names,
        len(train_items),
        len(heldout),
        len({(it.category, it.group) for it in heldout}),
        "full" if settings.full else "mask prompts",
        {
            "epochs": settings.epochs,
            "batch_size": settings.batch_size,
            "lr": settings.lr,
            "prompt_depth": None if settings.full else settings.prompt_depth,
            "seed": settings.seed,
        },
        before=evaluate(clip, text, heldout, y_held),
    )
    if settings.full:
        params = list(model.visual.parameters())
        for p in params:
            p.requires_grad_(True)
        lr = settings.lr if settings.lr is not None else 1e-5
        opt = torch.optim.AdamW(params, lr=lr, weight_decay=0.1)
    else:
        if clip.prompts is not None:
            clip.prompts.detach()
        clip.prompts = MaskPrompts.for_model(model.visual, settings.prompt_depth).to(clip.device)
        clip.prompts.attach(model.visual)
        report.settings["prompt_depth"] = clip.prompts.depth
        lr = settings.lr if settings.lr is not None else 0.01
        opt = torch.optim.AdamW(clip.prompts.parameters(), lr=lr, weight_decay=0.0)
    report.settings["lr"] = lr

    t0 = time.perf_counter()
    gen = np.random.default_rng(settings.seed)
    steps = math.ceil(len(train_items) / settings.batch_size) * settings.epochs
    bar = tqdm(total=steps, desc="train-classifier", unit="batch", disable=not progress, file=sys.stderr)
    try:
        for _epoch in range(settings.epochs):
            order = gen.permutation(len(train_items))
            items = [train_items[i] for i in order]
            labels = torch.tensor([y_train[i] for i in order], device=clip.device)
            losses = []
            for batch, coverage, idx in _batches(clip, items, settings.batch_size):
                logits = scale * clip.encode_images(batch, coverage) @ text.T
                loss = torch.nn.functional.cross_entropy(logits, labels[idx])
                opt.zero_grad()
                loss.backward()
                opt.step()
                losses.append(loss.item())
                if math.isnan(report.first_batch_loss):
                    report.first_batch_loss = round(losses[0], 4)
                bar.update(1)
                bar.set_postfix(loss=f"{losses[-1]:.3f}")
            report.epoch_loss.append(round(float(np.mean(losses)), 4))
            report.epoch_heldout.append(evaluate(clip, text, heldout, y_held))
            bar.set_postfix(
                loss=f"{report.epoch_loss[-1]:.3f}", heldout_top1=f"{report.epoch_heldout[-1]['top1']:.3f}"
            )
    finally:
        bar.close()
    for p in model.parameters():
        p.requires_grad_(False)
    report.after = report.epoch_heldout[-1]
    report.seconds = round(time.perf_counter() - t0, 1)
    return report


def save(clip: ClipModel, out: Path, full: bool) -> None:
    """Write what `train` tuned: the prompts file, or with `full` the whole model's state dict."""
    import torch

    out.parent.mkdir(parents=True, exist_ok=True)
    if full:
        torch.save(clip.model.state_dict(), out)
        return
    assert clip.prompts is not None
    visual = clip.model.visual
    clip.prompts.save(out, clip.name, clip.image_size, int(visual.patch_size[0]))
