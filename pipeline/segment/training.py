"""Training the `learned` segmenter (`seg2grasp train-segmenter`): data cache, targets, loss, loop, curves.

Data: frame directories with ground truth (`seg2grasp dataset`; any directory of frames with `masks.png`
works). Frames of the held-out test split (their `scene.json` or the directory's `manifest.json` says
`"split": "test"`) are refused. Validation frames (`--val DIR`) give the validation sr of every epoch.

1. **Cache** (`build_cache`): every frame once through `learned.frame_input` (the segmenter's own input
   preparation) and its true instance ids resized to the network scale (nearest), stored as one .npz per
   frame under `DATA/.cache/<version>/`; a rerun reuses it.
2. **Samples** (`sample`): a random crop (`crop` pixels square, at a random scale 0.75-1.33), random flips
   and quarter turns (the normal channels turned with the image), a colour gain, a height offset of +-5 mm.
3. **Targets** (`targets`), from the crop's instance ids: foreground; boundary (an object pixel with a
   4-neighbour of another id); per object its centre (the centroid, or the innermost pixel when the
   centroid is not well inside the mask), a Gaussian heat map (sigma `HEAT_SIGMA_PX`) over the object,
   the offset of every object pixel to its centre (in `OFFSET_UNIT` pixels) and the distance to the border
   normalised by the object's largest.
4. **Loss**: BCE(foreground) + BCE(boundary, positives x 2) + 10 MSE(heat) + L1(offsets, on objects)
   + 0.5 BCE(distance, on objects) (`LOSS_WEIGHTS`).
5. **Loop**: AdamW (lr `lr`, weight decay 1e-4), batch `batch`, a cosine learning rate over all epochs
   after a 100-step warm-up; an epoch is one crop of every training frame, in a seeded order. A checkpoint
   (`checkpoint.pt`: weights, optimiser, epoch, step, history) every `checkpoint_s` seconds and at the end
   of every epoch; a rerun resumes from it (with another `epochs` it goes on with the same weights and
   optimiser, the cosine stretched or shortened to the new length). After every epoch: validation sr (the
   paper's rule) on `val_frames` validation frames (evenly spaced) with the model's grouping (offsets: at
   the heat threshold of `HEAT_THRESHOLDS` that scores best there, written into the model file:
   `calibrate_heat_threshold`), `model.pt` (the inference file), `history.json`, `curve.png` (loss and
   validation sr) and a line in `train.log`.

Everything runs on the caller's thread (torch uses its own intra-op threads).
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from core.config import CellConfig, WorkspaceConfig
from core.errors import UserError
from core.frame import Frame, load_frame
from pipeline.segment.frames import evaluate, frame_dirs, frame_workspace, spread
from pipeline.segment.learned import (
    CHANNEL_SETS,
    GROUPINGS,
    OFFSET_UNIT,
    LearnedSegmenter,
    UNet,
    frame_input,
    load_model,
    parameter_count,
    save_model,
)

CACHE_VERSION = 1
HEAT_SIGMA_PX = 4.0
"""The centre heat map's Gaussian, network pixels."""
LOSS_WEIGHTS = {"foreground": 1.0, "boundary": 1.0, "heat": 10.0, "offset": 1.0, "distance": 0.5}
"""Heat at 100 (Panoptic-DeepLab's scale, for 10^5 steps) drowned the other terms in the shared features: on
8 fixed crops the foreground's BCE fell from 0.69 to 0.57 in 80 steps (0.18 in 40 alone) and the training
loss stalled near 4.1 with a validation sr of 0 after 300 steps. At 10 all terms fall together."""
WARMUP_STEPS = 100


@dataclass
class TrainSettings:
    """The recipe (every field is a `seg2grasp train-segmenter` option)."""

    epochs: int = 12
    batch: int = 8
    crop: int = 224
    lr: float = 2e-3
    ppm: float = 600.0
    widths: tuple[int, ...] = (16, 32, 64, 96, 128)
    channels: str = "rgbd"
    """A key of `learned.CHANNEL_SETS`: "rgbd" (all ten channels) or "depth" (normals and height)."""
    grouping: str = "offsets"
    """The grouping written into the model file ("offsets", "watershed" or "boundary")."""
    seed: int = 0
    init: str = ""
    """A model file (`save_model`) whose weights the training starts from ("": random); a fresh optimiser
    and schedule (a warm restart)."""
    checkpoint_s: float = 300.0
    val_frames: int = 80
    device: str = "cpu"
    threads: int = 0
    """torch intra-op threads (0: torch's default)."""


@dataclass
class History:
    steps: list[int] = field(default_factory=list)
    loss: list[float] = field(default_factory=list)
    """Mean training loss over each logged stretch of steps, at `steps`."""
    epochs: list[dict[str, Any]] = field(default_factory=list)
    """Per finished epoch: step, seconds, validation sr per grouping and group."""


# ---- data -----------------------------------------------------------------------------------------------
def build_cache(data: Path, ppm: float, progress: bool = True) -> list[Path]:
    """The cache files of every frame under `data` (built where missing); see the module docstring."""
    from tqdm import tqdm

    dirs = frame_dirs(data)
    cache = data / ".cache" / f"v{CACHE_VERSION}-ppm{ppm:g}"
    cache.mkdir(parents=True, exist_ok=True)
    out = []
    todo = [d for d in dirs if not (cache / f"{d.name}.npz").is_file()]
    bar = tqdm(
        todo, desc=f"cache {data.name}", unit="frame", file=sys.stderr, disable=not progress or not todo
    )
    for d in bar:
        frame = load_frame(d)
        net = frame_input(frame, frame_workspace(d), ppm)
        y0, y1, x0, x1 = net.roi
        assert frame.gt_masks is not None
        gt = frame.gt_masks[y0:y1, x0:x1]
        ids, inverse = np.unique(gt, return_inverse=True)
        compact = (
            inverse.reshape(gt.shape).astype(np.uint16) if ids[0] == 0 else inverse.reshape(gt.shape) + 1
        )
        if compact.max() > 255:
            raise UserError(f"{d}: more than 255 objects in one frame")
        labels = cv2.resize(compact.astype(np.uint8), net.x.shape[1::-1], interpolation=cv2.INTER_NEAREST)
        tmp = cache / f".{d.name}.tmp.npz"
        np.savez(tmp, x=net.x, y=labels)
        os.replace(tmp, cache / f"{d.name}.npz")
    for d in dirs:
        out.append(cache / f"{d.name}.npz")
    return out


def sample(
    x: npt.NDArray[np.uint8], y: npt.NDArray[np.uint8], crop: int, rng: np.random.Generator
) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.uint8]]:
    """A random augmented training crop (crop, crop, C) and its ids (crop, crop) of a cached frame."""
    s = math.exp(rng.uniform(math.log(0.75), math.log(1.33)))
    src = max(8, round(crop / s))
    h, w = y.shape
    if h < src or w < src:  # pad with "no reading" and background
        ph, pw = max(0, src - h), max(0, src - w)
        x = np.pad(x, ((0, ph), (0, pw), (0, 0)))
        y = np.pad(y, ((0, ph), (0, pw)))
        h, w = y.shape
    r0, c0 = int(rng.integers(0, h - src + 1)), int(rng.integers(0, w - src + 1))
    xc = x[r0 : r0 + src, c0 : c0 + src]
    yc = y[r0 : r0 + src, c0 : c0 + src]
    xc = np.concatenate(
        [
            cv2.resize(xc[..., i : i + 3], (crop, crop), interpolation=cv2.INTER_LINEAR).reshape(
                crop, crop, -1
            )
            for i in range(0, xc.shape[-1], 3)
        ],
        axis=-1,
    )
    yc = cv2.resize(yc, (crop, crop), interpolation=cv2.INTER_NEAREST)
    xc, yc = flip_turn(xc, yc, bool(rng.random() < 0.5), bool(rng.random() < 0.5), int(rng.integers(0, 4)))
    gain = rng.uniform(0.8, 1.2) * rng.uniform(0.93, 1.07, 6)
    xc[..., :6] = np.clip(xc[..., :6] * gain, 0, 255).astype(np.uint8)
    shift = int(rng.integers(-2, 3))  # +-4 mm of height
    h_ch = xc[..., 9].astype(np.int16)
    xc[..., 9] = np.where(h_ch > 0, np.clip(h_ch + shift, 1, 255), 0).astype(np.uint8)
    return xc, np.ascontiguousarray(yc)


def flip_turn(
    x: npt.NDArray[np.uint8], y: npt.NDArray[np.uint8], mirror_lr: bool, mirror_tb: bool, turns: int
) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.uint8]]:
    """Mirror and turn an input (h, w, 10) and its ids (h, w) by quarter turns counter-clockwise; the
    camera-frame normals (channels 6, 7: x right, y down) turn with the image."""
    x = x.copy()
    if mirror_lr:  # the normal's x changes sign
        x, y = x[:, ::-1], y[:, ::-1]
        x[..., 6] = 255 - x[..., 6]
    if mirror_tb:  # the normal's y changes sign
        x, y = x[::-1], y[::-1]
        x[..., 7] = 255 - x[..., 7]
    for _ in range(turns % 4):  # (nx, ny) -> (ny, -nx)
        x, y = np.rot90(x), np.rot90(y)
        nx = x[..., 6].copy()
        x[..., 6] = x[..., 7]
        x[..., 7] = 255 - nx
    return np.ascontiguousarray(x), np.ascontiguousarray(y)


def targets(y: npt.NDArray[np.uint8]) -> npt.NDArray[np.float32]:
    """(6, h, w) training targets of an id image (h, w): foreground, boundary, heat, offset y, offset x,
    distance (see the module docstring)."""
    from scipy import ndimage

    h, w = y.shape
    out = np.zeros((6, h, w), np.float32)
    fg = y > 0
    out[0] = fg
    edge = np.zeros((h, w), bool)
    edge[:, 1:] |= y[:, 1:] != y[:, :-1]
    edge[:, :-1] |= y[:, 1:] != y[:, :-1]
    edge[1:, :] |= y[1:, :] != y[:-1, :]
    edge[:-1, :] |= y[1:, :] != y[:-1, :]
    out[1] = edge & fg
    for k, sl in enumerate(ndimage.find_objects(y), start=1):
        if sl is None:
            continue
        r0, r1 = max(0, sl[0].start - 1), min(h, sl[0].stop + 1)
        c0, c1 = max(0, sl[1].start - 1), min(w, sl[1].stop + 1)
        m = y[r0:r1, c0:c1] == k
        dt = cv2.distanceTransform(np.pad(m, 1).astype(np.uint8), cv2.DIST_L2, 3)[1:-1, 1:-1]
        dmax = float(dt.max())
        rr, cc = np.nonzero(m)
        cy, cx = rr.mean(), cc.mean()
        iy, ix = int(round(cy)), int(round(cx))
        if not (0 <= iy < m.shape[0] and 0 <= ix < m.shape[1] and dt[iy, ix] >= 0.3 * dmax):
            iy, ix = np.unravel_index(int(np.argmax(dt)), dt.shape)
            cy, cx = float(iy), float(ix)
        d2 = (rr - cy) ** 2 + (cc - cx) ** 2
        gr, gc = rr + r0, cc + c0
        out[2, gr, gc] = np.exp(-d2 / (2 * HEAT_SIGMA_PX**2))
        out[3, gr, gc] = (cy - rr) / OFFSET_UNIT
        out[4, gr, gc] = (cx - cc) / OFFSET_UNIT
        out[5, gr, gc] = dt[rr, cc] / max(dmax, 1.0)
    return out


def loss_terms(pred: torch.Tensor, tgt: torch.Tensor) -> dict[str, torch.Tensor]:
    """The loss terms of a batch: predictions and targets (B, 6, h, w)."""
    bce = nn.functional.binary_cross_entropy_with_logits
    fg = tgt[:, 0]
    obj = fg.sum().clamp_min(1.0)
    terms = {
        "foreground": bce(pred[:, 0], fg),
        "boundary": bce(pred[:, 1], tgt[:, 1], pos_weight=torch.tensor(2.0, device=pred.device)),
        "heat": nn.functional.mse_loss(pred[:, 2], tgt[:, 2]),
        "offset": ((pred[:, 3:5] - tgt[:, 3:5]).abs().sum(1) * fg).sum() / obj,
        "distance": (bce(pred[:, 5], tgt[:, 5], reduction="none") * fg).sum() / obj,
    }
    return terms


def total_loss(terms: dict[str, torch.Tensor]) -> torch.Tensor:
    return sum(LOSS_WEIGHTS[k] * v for k, v in terms.items())  # type: ignore[return-value]


# ---- validation -----------------------------------------------------------------------------------------
def learned_segment(
    seg: LearnedSegmenter, grouping: str
) -> Callable[[Frame, WorkspaceConfig], npt.NDArray[np.uint16]]:
    """A frame -> ids function of a learned segmenter with the given grouping (for `evaluate`)."""
    from pipeline.fusion import prepare

    def run(frame: Frame, ws: WorkspaceConfig) -> npt.NDArray[np.uint16]:
        prep = prepare(frame, ws)
        return seg.segment(frame, prep.fused, prep.valid, prep.workspace, grouping=grouping)  # type: ignore[arg-type]

    return run


HEAT_THRESHOLDS = (0.05, 0.1, 0.15, 0.2, 0.3)


def calibrate_heat_threshold(
    seg: LearnedSegmenter, dirs: list[Path], thresholds: tuple[float, ...] = HEAT_THRESHOLDS
) -> tuple[float, dict[float, dict[str, Any]]]:
    """The centre heat map's threshold with the best validation sr (offsets grouping; ties: the higher),
    and `evaluate`'s figures at every threshold, from one forward pass per frame. A network that is still
    learning predicts low peaks, so a fixed threshold would hide what it has learned."""
    from pipeline.fusion import prepare
    from pipeline.metrics import segmentation_counts
    from pipeline.segment.frames import frame_group
    from pipeline.segment.learned import group, prepared_input
    from pipeline.segment.region import mask_region

    min_area = seg.cfg.min_area_px
    acc: dict[float, dict[str, list[int]]] = {t: {} for t in thresholds}
    for d in dirs:
        frame = load_frame(d)
        assert frame.gt_masks is not None
        prep = prepare(frame, frame_workspace(d))
        net = prepared_input(frame, prep.fused, prep.valid, prep.workspace, seg.ppm)
        out = seg.forward(net)
        region = mask_region(prep.workspace, prep.valid)
        for t in thresholds:
            ids = group(out, net, prep.valid.shape, region, min_area, "offsets", t)
            n_s, n_o = segmentation_counts(frame.gt_masks, ids, min_area)
            for g in ("all", frame_group(d)):
                a = acc[t].setdefault(g, [0, 0])
                a[0] += n_s
                a[1] += n_o
    per = {
        t: {
            g: {"sr": round(s / o, 4) if o else None, "segmented": s, "objects": o} for g, (s, o) in v.items()
        }
        for t, v in acc.items()
    }
    best = max(thresholds, key=lambda t: (per[t]["all"]["segmented"], t))
    return best, per


def calibrate_model(path: Path, val: Path, n_frames: int) -> dict[str, Any]:
    """`calibrate_heat_threshold` on `n_frames` validation frames of `val` (evenly spaced) for the model
    file `path`, written into its meta (`heat_threshold`, `calibration`). Returns the calibration."""
    from pipeline.segment.learned import load_model

    model, meta = load_model(path)
    seg = LearnedSegmenter(CellConfig().segmentation, path, model, meta)
    dirs = spread(frame_dirs(val), n_frames)
    best, per = calibrate_heat_threshold(seg, dirs)
    doc = torch.load(path, map_location="cpu", weights_only=True)
    calibration = {
        "heat_threshold": best,
        "frames": len(dirs),
        "val": str(val),
        "sr_all": {str(t): r["all"]["sr"] for t, r in per.items()},
    }
    doc["meta"]["heat_threshold"] = best
    doc["meta"]["calibration"] = calibration
    tmp = path.with_name(f".{path.name}.tmp")
    torch.save(doc, tmp)
    os.replace(tmp, path)
    return calibration


# ---- the loop ---------------------------------------------------------------------------------------------
def train(
    data: Path,
    out: Path,
    settings: TrainSettings,
    val: Path | None = None,
    progress: bool = True,
    max_steps: int = 0,
) -> dict[str, Any]:
    """Train (or resume) into `out`; returns the last epoch's record. `max_steps` > 0 stops after that many
    steps in this call (the tests' few steps), checkpointed so that a rerun resumes."""
    from tqdm import tqdm

    if settings.channels not in CHANNEL_SETS:
        raise UserError(f"--channels {settings.channels}: choose one of {', '.join(CHANNEL_SETS)}")
    if settings.grouping not in GROUPINGS:
        raise UserError(f"--grouping {settings.grouping}: choose {', '.join(GROUPINGS)}")
    if settings.epochs < 1 or settings.batch < 1 or settings.crop < 32:
        raise UserError("--epochs and --batch must be at least 1 and --crop at least 32")
    if settings.device.startswith("cuda") and not torch.cuda.is_available():
        raise UserError(f"--device {settings.device}: no CUDA device is available")
    if settings.threads > 0:
        torch.set_num_threads(settings.threads)
    out.mkdir(parents=True, exist_ok=True)
    log = open(out / "train.log", "a")  # noqa: SIM115 - closed in the finally below

    def say(msg: str) -> None:
        line = f"{time.strftime('%Y-%m-%d %H:%M:%S')} {msg}"
        log.write(line + "\n")
        log.flush()
        if progress:
            tqdm.write(line, file=sys.stderr)

    try:
        files = build_cache(data, settings.ppm, progress)
        val_dirs = spread(frame_dirs(val), settings.val_frames) if val is not None else []
        device = torch.device(settings.device)
        torch.manual_seed(settings.seed)
        model = UNet(settings.widths, CHANNEL_SETS[settings.channels]).to(device)
        opt = torch.optim.AdamW(model.parameters(), lr=settings.lr, weight_decay=1e-4)
        steps_per_epoch = max(1, len(files) // settings.batch)
        total = settings.epochs * steps_per_epoch
        history = History()
        epoch = step = 0
        ckpt = out / "checkpoint.pt"
        if ckpt.is_file():
            state = torch.load(ckpt, map_location=device, weights_only=False)
            saved = {k: v for k, v in state["settings"].items() if k != "epochs"}
            if saved != {k: v for k, v in _settings_key(settings).items() if k != "epochs"}:
                raise UserError(
                    f"{ckpt} was trained with other settings ({state['settings']}); use another --out "
                    "or delete it"
                )
            model.load_state_dict(state["model"])
            opt.load_state_dict(state["optimizer"])
            epoch, step = state["epoch"], state["step"]
            history = History(**state["history"])
            before = state["settings"].get("epochs", settings.epochs)
            if before != settings.epochs:  # a longer or shorter run: the cosine follows the new length
                say(f"--epochs {before} -> {settings.epochs}: the schedule now ends at step {total}")
            say(f"resumed at epoch {epoch + 1}, step {step} of {total}")
        else:
            if settings.init:
                init = load_model(Path(settings.init))[1]  # checks the file; then the unfused weights:
                doc = torch.load(settings.init, map_location=device, weights_only=True)
                if tuple(doc["widths"]) != model.widths or tuple(doc["channels"]) != model.channels:
                    raise UserError(f"--init {settings.init}: other widths or channels than this training's")
                model.load_state_dict(doc["state_dict"])
                say(f"starting from the weights of {settings.init} ({init.get('trained', {})})")
            say(
                f"training {parameter_count(model)} parameters on {len(files)} frames of {data} "
                f"({steps_per_epoch} steps per epoch, {settings.epochs} epochs); settings {asdict(settings)}"
            )

        def lr_at(s: int) -> float:
            if s < WARMUP_STEPS:
                return settings.lr * (s + 1) / WARMUP_STEPS
            return settings.lr * 0.5 * (1 + math.cos(math.pi * min(1.0, s / max(1, total))))

        def save_checkpoint() -> None:
            tmp = out / ".checkpoint.pt.tmp"
            torch.save(
                {
                    "model": model.state_dict(),
                    "optimizer": opt.state_dict(),
                    "epoch": epoch,
                    "step": step,
                    "history": asdict(history),
                    "settings": _settings_key(settings),
                },
                tmp,
            )
            os.replace(tmp, ckpt)

        bar = tqdm(
            total=total,
            initial=step,
            desc="train-segmenter",
            unit="step",
            file=sys.stderr,
            disable=not progress,
        )
        last_ckpt = time.monotonic()
        run_steps = 0
        losses: list[float] = []
        t_epoch = time.monotonic()
        while epoch < settings.epochs:
            order = np.random.default_rng([settings.seed, epoch]).permutation(len(files))
            model.train()
            while step < (epoch + 1) * steps_per_epoch:
                k = step - epoch * steps_per_epoch
                rng = np.random.default_rng([settings.seed, epoch, k])
                xs, ts = [], []
                for j in order[k * settings.batch : (k + 1) * settings.batch]:
                    with np.load(files[j]) as z:
                        xc, yc = sample(z["x"], z["y"], settings.crop, rng)
                    xs.append(xc[..., list(CHANNEL_SETS[settings.channels])].transpose(2, 0, 1))
                    ts.append(targets(yc))
                x = torch.from_numpy(np.stack(xs)).to(device).float()
                t = torch.from_numpy(np.stack(ts)).to(device)
                for g in opt.param_groups:
                    g["lr"] = lr_at(step)
                loss = total_loss(loss_terms(model(x), t))
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                losses.append(float(loss.detach()))
                step += 1
                run_steps += 1
                bar.update(1)
                if len(losses) >= 20:
                    history.steps.append(step)
                    history.loss.append(float(np.mean(losses)))
                    bar.set_postfix(loss=f"{history.loss[-1]:.3f}", epoch=epoch + 1)
                    losses = []
                if time.monotonic() - last_ckpt > settings.checkpoint_s:
                    save_checkpoint()
                    last_ckpt = time.monotonic()
                if max_steps and run_steps >= max_steps:
                    save_checkpoint()
                    say(f"stopped after {run_steps} steps (step {step} of {total}); a rerun resumes")
                    return {"step": step, "epoch": epoch}
            epoch += 1
            record = _end_of_epoch(
                model, out, settings, history, val_dirs, epoch, step, time.monotonic() - t_epoch
            )
            save_checkpoint()
            last_ckpt = t_epoch = time.monotonic()
            say(f"epoch {epoch}/{settings.epochs}: {json.dumps(record)}")
        bar.close()
        return history.epochs[-1] if history.epochs else {}
    finally:
        log.close()


def _settings_key(settings: TrainSettings) -> dict[str, Any]:
    """The settings that a resumed run must share with the checkpoint (not the bookkeeping ones)."""
    d = asdict(settings)
    for k in ("checkpoint_s", "val_frames", "device", "threads"):
        d.pop(k)
    d["widths"] = list(d["widths"])
    return d


def _end_of_epoch(
    model: UNet,
    out: Path,
    settings: TrainSettings,
    history: History,
    val_dirs: list[Path],
    epoch: int,
    step: int,
    seconds: float,
) -> dict[str, Any]:
    """Validate, write model.pt, history.json and curve.png; returns the epoch's record."""
    model.eval()
    meta = {
        "ppm": settings.ppm,
        "grouping": settings.grouping,
        "heat_threshold": 0.2,
        "trained": {"epochs": epoch, "steps": step, "settings": _settings_key(settings)},
    }
    record: dict[str, Any] = {"epoch": epoch, "step": step, "seconds": round(seconds, 1)}
    if val_dirs:
        seg = LearnedSegmenter(CellConfig().segmentation, out / "model.pt", model, meta)
        if settings.grouping == "offsets":
            best, per = calibrate_heat_threshold(seg, val_dirs)
            meta["heat_threshold"] = best
            record["heat_threshold"] = best
            record["val_offsets"] = per[best]
        else:
            run = learned_segment(seg, settings.grouping)
            record[f"val_{settings.grouping}"] = evaluate(
                run, val_dirs, CellConfig().segmentation.min_area_px
            )
    history.epochs.append(record)
    meta["validation"] = record
    tmp = out / ".model.pt.tmp"
    save_model(tmp, model, meta)
    os.replace(tmp, out / "model.pt")
    (out / "history.json").write_text(json.dumps(asdict(history), indent=1))
    plot_curves(history, out / "curve.png")
    model.train()
    return record


# ---- the curve ---------------------------------------------------------------------------------------------
def plot_curves(history: History, path: Path) -> None:
    """Training loss (left) and validation sr per grouping (right) against the step, as a PNG (OpenCV)."""
    w, h, pad = 520, 340, 50
    panels = []
    loss_series = [("loss", history.steps, history.loss, (200, 90, 30))]
    sr_series = []
    colours = [(40, 140, 40), (40, 40, 200), (160, 40, 160), (0, 0, 0)]
    keys = sorted({k for e in history.epochs for k in e if k.startswith("val_")})
    for key, colour in zip(keys, colours, strict=False):
        pts = [(e["step"], e[key]["all"]["sr"]) for e in history.epochs if key in e]
        pts = [(s, v) for s, v in pts if v is not None]
        if pts:
            sr_series.append((f"val sr ({key[4:]})", [p[0] for p in pts], [p[1] for p in pts], colour))
    for title, series, fixed in (
        ("training loss", loss_series, None),
        ("validation sr", sr_series, (0.0, 1.0)),
    ):
        img = np.full((h, w, 3), 255, np.uint8)
        cv2.putText(img, title, (pad, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
        xs = [x for _, s, _, _ in series for x in s]
        ys = [y for _, _, v, _ in series for y in v]
        if xs and ys:
            x0, x1 = 0, max(xs) or 1
            y0, y1 = fixed if fixed else (0.0, max(ys) * 1.05 or 1.0)
            if not fixed and len(ys) > 5:
                y1 = float(np.percentile(ys, 98)) * 1.1

            def px(
                x: float, y: float, x0: float = x0, x1: float = x1, y0: float = y0, y1: float = y1
            ) -> tuple[int, int]:
                u = pad + (x - x0) / max(x1 - x0, 1e-9) * (w - 2 * pad)
                v = h - pad - (min(max(y, y0), y1) - y0) / max(y1 - y0, 1e-9) * (h - 2 * pad)
                return int(round(u)), int(round(v))

            cv2.rectangle(img, (pad, pad), (w - pad, h - pad), (0, 0, 0), 1)
            for i in range(5):
                yv = y0 + (y1 - y0) * i / 4
                cv2.putText(
                    img,
                    f"{yv:.2f}",
                    (4, px(0, yv)[1] + 4),
                    cv2.FONT_HERSHEY_SIMPLEX,
                    0.38,
                    (0, 0, 0),
                    1,
                    cv2.LINE_AA,
                )
                xv = x0 + (x1 - x0) * i / 4
                cv2.putText(
                    img,
                    f"{xv:.0f}",
                    (px(xv, y0)[0] - 12, h - pad + 16),
                    cv2.FONT_HERSHEY_SIMPLEX,
                    0.38,
                    (0, 0, 0),
                    1,
                    cv2.LINE_AA,
                )
            cv2.putText(
                img, "step", (w // 2 - 15, h - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA
            )
            for n, (name, sx, sy, colour) in enumerate(series):
                pts = np.array([px(a, b) for a, b in zip(sx, sy, strict=True)], np.int32)
                cv2.polylines(img, [pts], False, colour, 2, cv2.LINE_AA)
                for p in pts if len(pts) < 40 else []:
                    cv2.circle(img, tuple(int(c) for c in p), 3, colour, -1)
                cv2.putText(
                    img,
                    name,
                    (pad + 8, pad + 18 + 18 * n),
                    cv2.FONT_HERSHEY_SIMPLEX,
                    0.45,
                    colour,
                    1,
                    cv2.LINE_AA,
                )
        panels.append(img)
    cv2.imwrite(str(path), np.concatenate(panels, axis=1))
