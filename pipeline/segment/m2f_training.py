"""The paper's Mask2Former recipe from a transformers config: `seg2grasp train-segmenter --arch mask2former`.

The paper trains Mask2Former (100 queries) class-agnostically on the fused input I of Eq. 1 with a
Tversky loss plus a classification loss, AdamW, lr 1e-4, batch 4. Here:

- **Model**: `Mask2FormerForUniversalSegmentation(m2f_config(size))`, randomly initialised (no weights
  are downloaded): "swin-t" is transformers' default (Swin-T backbone 2-2-6-2 of 96 channels, 6
  pixel-decoder layers, 10 decoder layers, 100 queries: the paper's model), "small" a CPU-sized one (Swin
  2-2-2-2 of 48 channels, 3 + 6 layers, 50 queries), "tiny" the test suite's (a few minutes would not train
  either of the others on 2 CPU cores).
- **Input**: I (0-255) through a `Mask2FormerImageProcessor` that resizes it to `image` (height, width),
  rescales, normalises with the ImageNet statistics and pads to a multiple of 32; the processor is saved
  beside the model, so the `mask2former` backend feeds the network exactly what it was trained on.
- **Loss**: per image, queries are matched to the true instances (Hungarian, `scipy`) on the cost
  1.5 (1 - p_object) + (1 - TI), TI the Tversky index of the predicted mask (sigmoid, at the network's 1/4
  resolution) and the true mask (area-downsampled), alpha 0.7 on false positives and beta 0.3 on false
  negatives (the paper's draft). Loss = mean over matched pairs of (1 - TI) + 1.5 x the cross-entropy of
  every query's class (object for matched queries, "no object" for the others, weighted 0.1), on the final
  and on every auxiliary decoder layer.
- **Optimiser**: AdamW, lr `lr` (1e-4), weight decay 0.05, batch `batch` (4); checkpoints, resume,
  validation sr per epoch with the `mask2former` backend, `history.json`, `curve.png` and `train.log`
  as for the U-Net (`pipeline.segment.training`).

Everything runs on the caller's thread.
"""

from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import torch

from core.config import CellConfig
from core.errors import UserError
from core.frame import load_frame
from pipeline.fusion import prepare
from pipeline.segment.frames import evaluate, frame_dirs, frame_workspace, spread
from pipeline.segment.training import History, plot_curves

TVERSKY_ALPHA, TVERSKY_BETA = 0.7, 0.3
CLASS_WEIGHT = 1.5
NO_OBJECT_WEIGHT = 0.1


@dataclass
class M2FSettings:
    """The recipe (every field is a `seg2grasp train-segmenter --arch mask2former` option)."""

    epochs: int = 5
    batch: int = 4
    lr: float = 1e-4
    size: str = "small"
    """"tiny", "small" or "swin-t" (`m2f_config`)."""
    image: tuple[int, int] = (288, 320)
    """Network input (height, width); the frames are resized to it."""
    seed: int = 0
    checkpoint_s: float = 300.0
    val_frames: int = 80
    device: str = "cpu"
    threads: int = 0


def m2f_config(size: str) -> Any:
    """A class-agnostic (one label) `Mask2FormerConfig`, randomly initialised (see the module docstring)."""
    from transformers import Mask2FormerConfig, SwinConfig

    stages = ["stage1", "stage2", "stage3", "stage4"]
    if size == "swin-t":
        return Mask2FormerConfig(num_labels=1)
    if size == "small":
        backbone = SwinConfig(
            embed_dim=48, depths=[2, 2, 2, 2], num_heads=[2, 4, 8, 16], window_size=7, out_features=stages
        )
        return Mask2FormerConfig(
            backbone_config=backbone,
            feature_size=128,
            mask_feature_size=128,
            hidden_dim=128,
            encoder_feedforward_dim=512,
            encoder_layers=3,
            decoder_layers=6,
            num_attention_heads=4,
            dim_feedforward=512,
            num_queries=50,
            num_labels=1,
        )
    if size == "tiny":
        backbone = SwinConfig(
            embed_dim=16, depths=[1, 1, 1, 1], num_heads=[1, 1, 1, 1], window_size=4, out_features=stages
        )
        return Mask2FormerConfig(
            backbone_config=backbone,
            feature_size=32,
            mask_feature_size=32,
            hidden_dim=32,
            encoder_feedforward_dim=64,
            encoder_layers=1,
            decoder_layers=2,
            num_attention_heads=2,
            dim_feedforward=64,
            num_queries=20,
            num_labels=1,
        )
    raise UserError(f"--m2f-size {size}: choose tiny, small or swin-t")


def tversky(prob: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Tversky index of every predicted mask against every true one: prob (Q, P), target (G, P) -> (Q, G)."""
    tp = prob @ target.T
    fp = prob.sum(1, keepdim=True) - tp
    fn = target.sum(1)[None, :] - tp
    return tp / (tp + TVERSKY_ALPHA * fp + TVERSKY_BETA * fn + 1e-6)


def set_loss(
    class_logits: torch.Tensor, mask_logits: torch.Tensor, targets: list[torch.Tensor]
) -> torch.Tensor:
    """The paper's loss of one decoder layer's output for a batch: class logits (B, Q, 2), mask logits
    (B, Q, h, w), true masks per image (G_i, h, w) in [0, 1]."""
    from scipy.optimize import linear_sum_assignment

    total = class_logits.new_zeros(())
    weight = class_logits.new_tensor([1.0, NO_OBJECT_WEIGHT])
    for b, target in enumerate(targets):
        prob = mask_logits[b].flatten(1).sigmoid()
        labels = torch.ones(class_logits.shape[1], dtype=torch.long, device=class_logits.device)  # no object
        mask_loss = class_logits.new_zeros(())
        if target.shape[0]:
            ti = tversky(prob, target.flatten(1))
            p_obj = class_logits[b].softmax(-1)[:, 0]
            cost = CLASS_WEIGHT * (1 - p_obj)[:, None] + (1 - ti)
            q, g = linear_sum_assignment(cost.detach().cpu().numpy())
            q_t = torch.as_tensor(q, device=class_logits.device)
            g_t = torch.as_tensor(g, device=class_logits.device)
            labels[q_t] = 0
            mask_loss = (1 - ti[q_t, g_t]).mean()
        cls_loss = torch.nn.functional.cross_entropy(class_logits[b], labels, weight=weight)
        total = total + mask_loss + CLASS_WEIGHT * cls_loss
    return total / max(1, len(targets))


def _batch(
    dirs: list[Path], processor: Any, image: tuple[int, int], mask_size: tuple[int, int], device: torch.device
) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """pixel_values (B, 3, H, W) of the frames' fused images and their true masks at the mask resolution."""
    images, masks = [], []
    hh, ww = image
    for d in dirs:
        frame = load_frame(d)
        prep = prepare(frame, frame_workspace(d))
        images.append(np.clip(np.round(prep.fused * 255.0), 0, 255).astype(np.uint8))
        assert frame.gt_masks is not None
        gt = cv2.resize(frame.gt_masks, (ww, hh), interpolation=cv2.INTER_NEAREST)
        ids = [int(i) for i in np.unique(gt) if i]
        stack = (
            np.stack([(gt == i).astype(np.float32) for i in ids])
            if ids
            else np.zeros((0, hh, ww), np.float32)
        )
        small = torch.from_numpy(stack)[None]
        if ids:  # area-downsampled to the network's mask resolution: soft targets
            small = torch.nn.functional.interpolate(small, size=mask_size, mode="area")
        else:
            small = torch.zeros((1, 0, *mask_size))
        masks.append(small[0].to(device))
    pixels = processor(images=images, return_tensors="pt", input_data_format="channels_last")["pixel_values"]
    return pixels.to(device), masks


def train_mask2former(
    data: Path,
    out: Path,
    settings: M2FSettings,
    val: Path | None = None,
    progress: bool = True,
    max_steps: int = 0,
) -> dict[str, Any]:
    """Train (or resume) a Mask2Former into `out` (a `save_pretrained` directory the `mask2former` backend
    loads); returns the last epoch's record. `max_steps` > 0 stops after that many steps in this call."""
    from tqdm import tqdm
    from transformers import Mask2FormerForUniversalSegmentation, Mask2FormerImageProcessor

    from pipeline.segment.mask2former import Mask2FormerSegmenter

    if settings.epochs < 1 or settings.batch < 1:
        raise UserError("--epochs and --batch must be at least 1")
    if settings.device.startswith("cuda") and not torch.cuda.is_available():
        raise UserError(f"--device {settings.device}: no CUDA device is available")
    if settings.threads > 0:
        torch.set_num_threads(settings.threads)
    files = frame_dirs(data)
    val_dirs = spread(frame_dirs(val), settings.val_frames) if val is not None else []
    out.mkdir(parents=True, exist_ok=True)
    device = torch.device(settings.device)
    torch.manual_seed(settings.seed)
    model = Mask2FormerForUniversalSegmentation(m2f_config(settings.size)).to(device)
    processor = Mask2FormerImageProcessor(
        do_resize=True,
        size={"height": settings.image[0], "width": settings.image[1]},
        size_divisor=32,
        do_reduce_labels=False,
    )
    opt = torch.optim.AdamW(model.parameters(), lr=settings.lr, weight_decay=0.05)
    steps_per_epoch = max(1, len(files) // settings.batch)
    total = settings.epochs * steps_per_epoch
    history = History()
    epoch = step = 0
    ckpt = out / "checkpoint.pt"
    key = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(settings).items()}
    for k in ("checkpoint_s", "val_frames", "device", "threads"):
        key.pop(k)
    with open(out / "train.log", "a") as log:

        def say(msg: str) -> None:
            line = f"{time.strftime('%Y-%m-%d %H:%M:%S')} {msg}"
            log.write(line + "\n")
            log.flush()
            if progress:
                tqdm.write(line, file=sys.stderr)

        if ckpt.is_file():
            state = torch.load(ckpt, map_location=device, weights_only=False)
            if state["settings"] != key:
                raise UserError(
                    f"{ckpt} was trained with other settings ({state['settings']}); use another --out"
                )
            model.load_state_dict(state["model"])
            opt.load_state_dict(state["optimizer"])
            epoch, step, history = state["epoch"], state["step"], History(**state["history"])
            say(f"resumed at epoch {epoch + 1}, step {step} of {total}")
        else:
            n = sum(p.numel() for p in model.parameters())
            say(
                f"training Mask2Former ({settings.size}, {n} parameters) on {len(files)} frames of {data}; "
                f"{key}"
            )

        def save_checkpoint() -> None:
            tmp = out / ".checkpoint.pt.tmp"
            torch.save(
                {
                    "model": model.state_dict(),
                    "optimizer": opt.state_dict(),
                    "epoch": epoch,
                    "step": step,
                    "history": asdict(history),
                    "settings": key,
                },
                tmp,
            )
            os.replace(tmp, ckpt)

        bar = tqdm(
            total=total,
            initial=step,
            desc="train mask2former",
            unit="step",
            file=sys.stderr,
            disable=not progress,
        )
        mask_size = (settings.image[0] // 4, settings.image[1] // 4)
        last_ckpt, run_steps, losses, t_epoch = time.monotonic(), 0, [], time.monotonic()
        while epoch < settings.epochs:
            order = np.random.default_rng([settings.seed, epoch]).permutation(len(files))
            model.train()
            while step < (epoch + 1) * steps_per_epoch:
                k = step - epoch * steps_per_epoch
                batch = [files[j] for j in order[k * settings.batch : (k + 1) * settings.batch]]
                pixels, masks = _batch(batch, processor, settings.image, mask_size, device)
                outputs = model(pixel_values=pixels, output_auxiliary_logits=True)
                layers = [(outputs.class_queries_logits, outputs.masks_queries_logits)]
                layers += [
                    (a["class_queries_logits"], a["masks_queries_logits"])
                    for a in outputs.auxiliary_logits or []
                ]
                loss = sum(set_loss(c, _fit(m, mask_size), masks) for c, m in layers) / len(layers)
                opt.zero_grad(set_to_none=True)
                loss.backward()  # type: ignore[union-attr]
                opt.step()
                losses.append(float(loss.detach()))  # type: ignore[union-attr]
                step += 1
                run_steps += 1
                bar.update(1)
                if len(losses) >= 5:
                    history.steps.append(step)
                    history.loss.append(float(np.mean(losses)))
                    bar.set_postfix(loss=f"{history.loss[-1]:.3f}", epoch=epoch + 1)
                    losses = []
                if time.monotonic() - last_ckpt > settings.checkpoint_s:
                    save_checkpoint()
                    last_ckpt = time.monotonic()
                if max_steps and run_steps >= max_steps:
                    save_checkpoint()
                    model.save_pretrained(out)
                    processor.save_pretrained(out)
                    say(f"stopped after {run_steps} steps (step {step} of {total}); a rerun resumes")
                    return {"step": step, "epoch": epoch}
            epoch += 1
            model.eval()
            model.save_pretrained(out)
            processor.save_pretrained(out)
            record: dict[str, Any] = {
                "epoch": epoch,
                "step": step,
                "seconds": round(time.monotonic() - t_epoch, 1),
            }
            if val_dirs:
                cfg = CellConfig()
                cfg.segmentation.mask2former_checkpoint = str(out)
                cfg.segmentation.device = settings.device
                seg = Mask2FormerSegmenter(cfg.segmentation)

                def run(frame: Any, ws: Any, seg: Any = seg) -> npt.NDArray[np.uint16]:
                    prep = prepare(frame, ws)
                    return seg.segment(frame, prep.fused, prep.valid, prep.workspace)

                record["val_mask2former"] = evaluate(run, val_dirs, cfg.segmentation.min_area_px)
            history.epochs.append(record)
            (out / "history.json").write_text(json.dumps(asdict(history), indent=1))
            plot_curves(history, out / "curve.png")
            save_checkpoint()
            last_ckpt = t_epoch = time.monotonic()
            say(f"epoch {epoch}/{settings.epochs}: {json.dumps(record)}")
        bar.close()
    return history.epochs[-1] if history.epochs else {}


def _fit(mask_logits: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Mask logits at the targets' resolution (they already are, unless the image was padded)."""
    if tuple(mask_logits.shape[-2:]) == size:
        return mask_logits
    return mask_logits[..., : size[0], : size[1]]
