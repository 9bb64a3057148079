"""Mask-CLIP's mask prompts (OVSeg) on a tiny random open_clip ViT, and `seg2grasp train-classifier` on a
small mask-category folder made here: the hooks against a hand-written OVSeg forward pass, the prompts
file through `make_classifier`, a few training steps that lower the loss, and bad input as one line."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import cv2
import numpy as np
import open_clip
import pytest
import torch

from app.cli import main
from core.config import Category, CellConfig, ClassificationConfig, VocabularyConfig
from core.errors import UserError
from core.frame import Frame, Intrinsics
from pipeline.classify import make_classifier
from pipeline.classify.clip import ClipClassifier, mask_clip_input
from pipeline.classify.dataset import read_folder, split, write_masked_image
from pipeline.classify.mask_prompts import MaskPrompts, patch_keep

TINY = {
    "embed_dim": 32,
    "vision_cfg": {"image_size": 32, "layers": 3, "width": 32, "patch_size": 8, "head_width": 16},
    "text_cfg": {"context_length": 16, "vocab_size": 49408, "width": 32, "heads": 2, "layers": 1},
}
SHAPES = ("square", "disc", "triangle")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    """A tiny random 3-block ViT open_clip model saved as a user would, with a cell.toml naming it."""
    d = tmp_path_factory.mktemp("prompt-clip")
    (d / "tiny-prompt-clip.json").write_text(json.dumps(TINY))
    open_clip.add_model_config(d / "tiny-prompt-clip.json")
    torch.manual_seed(0)
    torch.save(open_clip.create_model("tiny-prompt-clip").state_dict(), d / "tiny.pt")
    (d / "cell.toml").write_text(
        '[classification]\nbackend = "clip"\nclip_model = "tiny-prompt-clip.json"\n'
        'clip_checkpoint = "tiny.pt"\n'
    )
    return d


def config(d: Path, prompts: str = "") -> CellConfig:
    return CellConfig(
        classification=ClassificationConfig(
            backend="clip",
            clip_model="tiny-prompt-clip.json",
            clip_checkpoint="tiny.pt",
            mask_prompts=prompts,
            min_confidence=0.0,
        ),
        vocabulary=VocabularyConfig([Category(s) for s in SHAPES]),
        source=str(d / "cell.toml"),
    )


def ovseg_reference(visual, x: torch.Tensor, keep: torch.Tensor, prompts: torch.Tensor) -> torch.Tensor:
    """OVSeg's VisualTransformer forward written out by hand: masked-out patch tokens replaced right after
    conv1 by prompts[0], then before block d by prompts[d]; the class token untouched."""
    t = visual.conv1(x).flatten(2).permute(0, 2, 1)  # (N, grid^2, width)
    t = torch.where(keep[..., None], t, prompts[0])
    cls = visual.class_embedding.expand(t.shape[0], 1, -1)
    t = visual.ln_pre(torch.cat([cls, t], dim=1) + visual.positional_embedding)
    for d, block in enumerate(visual.transformer.resblocks):
        if 0 < d < prompts.shape[0]:
            t = torch.cat([t[:, :1], torch.where(keep[..., None], t[:, 1:], prompts[d])], dim=1)
        t = block(t)
    return visual.ln_post(t[:, 0]) @ visual.proj


@pytest.mark.parametrize("depth", [1, 3])
def test_hooks_compute_ovseg_mask_prompting(tiny, depth):
    model = open_clip.create_model("tiny-prompt-clip", pretrained=str(tiny / "tiny.pt")).eval()
    visual = model.visual
    torch.manual_seed(1)
    x = torch.randn(4, 3, 32, 32)
    keep = torch.rand(4, 16) > 0.5
    keep[0] = True  # every patch inside: nothing prompted
    plain = visual(x)
    prompts = MaskPrompts.for_model(visual, depth)
    assert prompts.depth == depth and prompts.prompts.shape == (depth, 16, 32)
    assert 0.01 < float(prompts.prompts.detach().std()) < 0.04  # OVSeg's N(0, 0.02)
    prompts.attach(visual)
    with prompts.masked(keep):
        hooked = visual(x)
    expected = ovseg_reference(visual, x, keep, prompts.prompts)
    torch.testing.assert_close(hooked, expected, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(hooked[0], plain[0], rtol=1e-5, atol=1e-5)
    assert not torch.allclose(hooked[1:], plain[1:], atol=1e-3)
    torch.testing.assert_close(visual(x), plain)  # outside `masked`: plain CLIP
    prompts.detach()
    with prompts.masked(keep):
        torch.testing.assert_close(visual(x), plain)  # detached: the hooks are gone


def test_patch_mask_keeps_a_patch_with_any_pixel_inside():
    coverage = torch.zeros(1, 32, 32)
    coverage[0, 9, 17] = 0.25  # one partly covered pixel in patch (1, 2)
    coverage[0, 24:, 24:] = 1.0  # the whole last patch
    keep = patch_keep(coverage, (4, 4))
    assert keep.shape == (1, 16)
    assert sorted(torch.nonzero(keep[0]).flatten().tolist()) == [1 * 4 + 2, 15]
    image, inside = mask_clip_input(np.zeros((8, 8, 3), np.uint8), np.eye(8, dtype=bool), 32, (0.5, 0.5, 0.5))
    assert inside.shape == (32, 32) and 0 < inside.mean() < 0.5 and inside.max() <= 1.0


def frame_with_shapes(seed: int) -> tuple[Frame, list[np.ndarray]]:
    rng = np.random.default_rng(seed)
    color = rng.integers(0, 256, (96, 128, 3), dtype=np.uint8)
    masks = [shape_mask(s, (96, 128), (30 + 10 * i, 30 + 35 * i), 14) for i, s in enumerate(SHAPES)]
    for m in masks:
        color[m] = rng.integers(40, 256, 3)
    return Frame(color, np.full((96, 128), 0.6, np.float32), Intrinsics(128, 96, 100, 100, 64, 48)), masks


def shape_mask(shape: str, size: tuple[int, int], centre: tuple[int, int], r: int) -> np.ndarray:
    m = np.zeros(size, np.uint8)
    cy, cx = centre
    if shape == "square":
        cv2.rectangle(m, (cx - r, cy - r), (cx + r, cy + r), 1, -1)
    elif shape == "disc":
        cv2.circle(m, (cx, cy), r, 1, -1)
    else:
        pts = np.array([[cx, cy - r], [cx - r, cy + r], [cx + r, cy + r]], np.int32)
        cv2.fillPoly(m, [pts], 1)
    return m.astype(bool)


def mask_category_folder(root: Path, objects: int = 4, views: int = 4, seed: int = 0) -> None:
    """One folder per shape; each object has its own colour and size, each view its own pose."""
    rng = np.random.default_rng(seed)
    for shape in SHAPES:
        for o in range(objects):
            rgb = rng.integers(40, 256, 3)
            r = int(rng.integers(14, 24))
            for v in range(views):
                img = np.zeros((64, 64, 3), np.uint8)
                m = shape_mask(shape, (64, 64), tuple(int(c) for c in rng.integers(26, 38, 2)), r)
                img[m] = rgb
                write_masked_image(root / shape / f"{shape}-{o}__v{v}.png", img, m)


def test_prompts_file_loads_with_the_checkpoint(tiny, tmp_path):
    plain = make_classifier(config(tiny))
    assert isinstance(plain, ClipClassifier) and plain.clip.prompts is None
    prompts = MaskPrompts.for_model(plain.model.visual, 2)
    with torch.no_grad():
        prompts.prompts.normal_(0.0, 1.0)  # strong prompts, so the effect is plain to see
    prompts.save(tmp_path / "p.safetensors", "tiny-prompt-clip", 32, 8)
    tuned = make_classifier(config(tiny, str(tmp_path / "p.safetensors")))
    assert isinstance(tuned, ClipClassifier) and tuned.clip.prompts is not None
    torch.testing.assert_close(tuned.clip.prompts.prompts, prompts.prompts)
    frame, masks = frame_with_shapes(0)
    pts = frame.points_camera()
    _, p_plain = plain.probabilities(frame, masks, pts)
    _, p_tuned = tuned.probabilities(frame, masks, pts)
    np.testing.assert_allclose(p_tuned.sum(axis=1), 1.0, atol=1e-6)
    assert np.abs(p_tuned - p_plain).max() > 1e-3

    # every mask's own patches are kept, the others prompted: the same as one image at a time
    batch, coverage = tuned.clip.image_batch(frame.color, masks)
    with torch.inference_mode():
        together = tuned.clip.encode_images(batch, coverage)
        alone = torch.cat([tuned.clip.encode_images(batch[i : i + 1], coverage[i : i + 1]) for i in range(3)])
    torch.testing.assert_close(together, alone, rtol=1e-4, atol=1e-5)

    # the pool's threads classify at once, each with its own patch masks
    results: dict[int, np.ndarray] = {}

    def work(i: int) -> None:
        results[i] = tuned.probabilities(frame, masks[i : i + 1], pts)[1]

    threads = [threading.Thread(target=work, args=(i,)) for i in range(3) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for i in range(3):
        np.testing.assert_allclose(results[i][0], p_tuned[i], rtol=1e-4, atol=1e-6)


def test_bad_prompts_files_give_one_line(tiny, tmp_path):
    with pytest.raises(UserError, match="mask_prompts: file not found"):
        make_classifier(config(tiny, str(tmp_path / "none.safetensors")))
    (tmp_path / "junk.safetensors").write_bytes(b"junk")
    with pytest.raises(UserError, match="is not a mask prompts file") as e:
        make_classifier(config(tiny, str(tmp_path / "junk.safetensors")))
    assert "\n" not in str(e.value)
    other = MaskPrompts(1, (4, 4), 32)
    other.save(tmp_path / "other.safetensors", "ViT-B-32", 224, 32)
    with pytest.raises(UserError, match="tuned for 'ViT-B-32', not for 'tiny-prompt-clip'"):
        make_classifier(config(tiny, str(tmp_path / "other.safetensors")))
    wide = MaskPrompts(1, (4, 4), 48)
    wide.save(tmp_path / "wide.safetensors", "tiny-prompt-clip", 32, 8)
    with pytest.raises(UserError, match=r"do not fit this image tower \(grid 4x4, width 32, 3 blocks\)"):
        make_classifier(config(tiny, str(tmp_path / "wide.safetensors")))


def test_split_holds_out_whole_objects(tmp_path):
    mask_category_folder(tmp_path, objects=5, views=3)
    names, items = read_folder(tmp_path)
    assert names == sorted(SHAPES) and len(items) == 45
    train, held = split(items, 0.2)
    assert len(held) == 9  # one object of five per category, all three of its views
    held_objects = {(i.category, i.group) for i in held}
    assert len(held_objects) == 3 and not held_objects & {(i.category, i.group) for i in train}
    assert split(items, 0.2) == (train, held)  # seeded


def test_train_classifier_lowers_the_loss_and_writes_prompts(tiny, tmp_path, capsys):
    data = tmp_path / "mc"
    mask_category_folder(data)
    out = tmp_path / "prompts.safetensors"
    argv = ["train-classifier", "--data", str(data), "--out", str(out), "--config", str(tiny / "cell.toml")]
    argv += ["--epochs", "4", "--batch-size", "12", "--lr", "0.05", "--heldout", "0.25", "--quiet"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "held out, before: top-1" in printed and "held out, after:" in printed
    report = json.loads(out.with_suffix(".json").read_text())
    assert report["train_images"] == 36 and report["heldout_images"] == 12 and report["heldout_objects"] == 3
    assert report["mode"] == "mask prompts" and report["settings"]["prompt_depth"] == 1
    loss = report["epoch_loss"]
    assert len(loss) == 4 and loss[-1] < loss[0] - 0.05, loss
    for scores in (report["before"], report["after"]):
        assert 0.0 <= scores["top1"] <= scores["top3"] <= 1.0 and scores["images"] == 12

    # the tuned prompts load with the checkpoint and change what the classifier says
    cfg = config(tiny, str(out))
    tuned = make_classifier(cfg)
    assert isinstance(tuned, ClipClassifier) and tuned.clip.prompts is not None
    assert tuned.clip.prompts.depth == 1

    deep = tmp_path / "deep.safetensors"
    argv = ["train-classifier", "--data", str(data), "--out", str(deep), "--config", str(tiny / "cell.toml")]
    assert main([*argv, "--epochs", "1", "--prompt-depth", "9", "--quiet"]) == 0
    assert json.loads(deep.with_suffix(".json").read_text())["settings"]["prompt_depth"] == 3  # all blocks


def test_train_classifier_full_writes_a_checkpoint(tiny, tmp_path):
    data = tmp_path / "mc"
    mask_category_folder(data, objects=3, views=2)
    out = tmp_path / "full.pt"
    argv = ["train-classifier", "--data", str(data), "--out", str(out), "--config", str(tiny / "cell.toml")]
    assert main([*argv, "--epochs", "1", "--full", "--lr", "1e-3", "--quiet"]) == 0
    tuned = torch.load(out)
    original = torch.load(tiny / "tiny.pt")
    assert tuned.keys() == original.keys()
    assert not torch.equal(tuned["visual.proj"], original["visual.proj"])  # the image tower learned
    assert torch.equal(tuned["token_embedding.weight"], original["token_embedding.weight"])  # text frozen
    cfg = config(tiny)
    cfg.classification.clip_checkpoint = str(out)
    assert isinstance(make_classifier(cfg), ClipClassifier)


def test_train_classifier_bad_input_is_one_error_line(tiny, tmp_path, capsys):
    base = ["train-classifier", "--out", str(tmp_path / "p.safetensors"), "--config", str(tiny / "cell.toml")]
    assert main([*base, "--data", str(tmp_path / "missing")]) == 2
    assert capsys.readouterr().err.strip() == f"error: --data: not a directory: {tmp_path / 'missing'}"
    one = tmp_path / "one"
    write_masked_image(one / "box" / "a__v0.png", np.zeros((8, 8, 3), np.uint8), np.ones((8, 8), bool))
    assert main([*base, "--data", str(one)]) == 2
    err = capsys.readouterr().err
    assert (
        err.startswith("error: --data:") and "at least two category folders" in err and err.count("\n") == 1
    )
    assert main([*base, "--data", str(one), "--epochs", "0"]) == 2
    assert capsys.readouterr().err == "error: --epochs must be at least 1\n"
