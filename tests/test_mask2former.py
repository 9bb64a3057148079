"""The mask2former segmenter: a tiny random Mask2Former (Swin backbone, 100 queries) saved with
`save_pretrained` and loaded back through `make_segmenter`, as the application does."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from transformers import (
    Mask2FormerConfig,
    Mask2FormerForUniversalSegmentation,
    Mask2FormerImageProcessor,
    SwinConfig,
)

from core.config import load_config
from core.errors import UserError
from core.frame import Frame, Intrinsics
from pipeline.segment import make_segmenter
from pipeline.segment.mask2former import Mask2FormerSegmenter
from pipeline.segment.region import mask_region

H, W = 96, 128


def tiny_model(num_labels: int = 1, seed: int = 0) -> Mask2FormerForUniversalSegmentation:
    backbone = SwinConfig(
        embed_dim=16,
        depths=[1, 1, 1, 1],
        num_heads=[1, 1, 1, 1],
        window_size=4,
        out_features=["stage1", "stage2", "stage3", "stage4"],
    )
    cfg = Mask2FormerConfig(
        backbone_config=backbone,
        feature_size=32,
        mask_feature_size=32,
        hidden_dim=32,
        encoder_feedforward_dim=64,
        encoder_layers=1,
        decoder_layers=2,
        num_attention_heads=2,
        dim_feedforward=64,
        num_queries=100,
        num_labels=num_labels,
    )
    torch.manual_seed(seed)
    return Mask2FormerForUniversalSegmentation(cfg).eval()


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("m2f") / "model"
    tiny_model().save_pretrained(d)
    return d


def write_config(d: Path, checkpoint: str, threshold: float = 0.0, min_area: int = 20) -> Path:
    p = d / "cell.toml"
    p.write_text(
        "[segmentation]\n"
        'backend = "mask2former"\n'
        f'mask2former_checkpoint = "{checkpoint}"\n'
        f"mask2former_score_threshold = {threshold}\n"
        f"min_area_px = {min_area}\n"
    )
    return p


def inputs(seed: int = 0) -> tuple[Frame, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    color = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    depth = rng.uniform(0.5, 0.6, (H, W)).astype(np.float32)
    frame = Frame(color, depth, Intrinsics(W, H, 100.0, 100.0, W / 2, H / 2))
    inv = 1 - (depth - depth.min()) / (depth.max() - depth.min())
    fused = (color / 255.0 * inv[..., None]).astype(np.float32)
    valid = depth > 0
    workspace = valid.copy()
    workspace[:, : W // 3] = False
    return frame, fused, valid, workspace


def painted(scores, kept, logits, workspace, min_area):
    """Reference: paint masks from the worst to the best score (the best ends on top), then apply the
    workspace and the area rule, ids by descending score."""
    owner = np.full((H, W), -1)
    for j in np.argsort(scores[kept], kind="stable"):
        owner[logits[j] > 0] = j
    owner[~workspace] = -1
    order = [j for j in np.argsort(-scores[kept], kind="stable") if (owner == j).sum() >= min_area]
    out = np.zeros((H, W), np.uint16)
    for new, j in enumerate(order, start=1):
        out[owner == j] = new
    return out


def test_loads_through_make_segmenter_and_resolves_overlaps_by_score(checkpoint, tmp_path):
    (tmp_path / "weights").symlink_to(checkpoint, target_is_directory=True)
    cfg = load_config(write_config(tmp_path, "weights"))  # relative to the configuration file
    seg = make_segmenter(cfg)
    assert isinstance(seg, Mask2FormerSegmenter) and seg.num_queries == 100
    saved = Mask2FormerForUniversalSegmentation.from_pretrained(checkpoint)
    for (k, a), b in zip(seg.model.state_dict().items(), saved.state_dict().values(), strict=True):
        assert torch.equal(a, b), k

    frame, fused, valid, workspace = inputs()
    ids = seg.segment(frame, fused, valid, workspace)
    assert ids.dtype == np.uint16 and ids.shape == (H, W)
    assert not ids[~workspace].any()
    n = int(ids.max())
    assert n >= 2  # a random model at threshold 0 proposes many overlapping masks
    assert set(np.unique(ids)) == set(range(n + 1))
    assert np.bincount(ids.ravel())[1:].min() >= 20

    scores, kept, logits = seg.query_scores_and_masks(fused)
    assert scores.shape == (100,) and logits.shape == (kept.size, H, W)
    assert np.all((scores >= 0) & (scores <= 1))
    np.testing.assert_array_equal(ids, painted(scores, kept, logits, workspace, 20))


def test_masks_cover_the_depth_holes_inside_the_workspace_not_outside_it(checkpoint, tmp_path):
    """A pixel without a depth reading inside the workspace's outline belongs to the object there (the
    true masks include it); outside the outline nothing is claimed."""
    frame, fused, valid, workspace = inputs()
    valid[40:56, 60:90] = False  # a dark or shiny patch: no depth reading
    workspace &= valid
    ids = make_segmenter(load_config(write_config(tmp_path, str(checkpoint)))).segment(
        frame, fused, valid, workspace
    )
    assert ids[40:56, 60:90].any(), "the depth hole inside the workspace is cut out of the masks"
    assert not ids[:, : W // 3].any()
    scores, kept, logits = seg_scores(checkpoint, tmp_path, fused)
    np.testing.assert_array_equal(ids, painted(scores, kept, logits, mask_region(workspace, valid), 20))


def seg_scores(checkpoint, tmp_path, fused):
    return make_segmenter(load_config(write_config(tmp_path, str(checkpoint)))).query_scores_and_masks(fused)


def test_score_threshold_and_min_area_drop_masks(checkpoint, tmp_path):
    frame, fused, valid, workspace = inputs()
    all_ids = make_segmenter(load_config(write_config(tmp_path, str(checkpoint)))).segment(
        frame, fused, valid, workspace
    )
    seg = make_segmenter(load_config(write_config(tmp_path, str(checkpoint), min_area=400)))
    big = seg.segment(frame, fused, valid, workspace)
    assert 0 < big.max() < all_ids.max()
    assert np.bincount(big.ravel())[1:].min() >= 400
    seg = make_segmenter(load_config(write_config(tmp_path, str(checkpoint), threshold=1.0)))
    assert not seg.segment(frame, fused, valid, workspace).any()


def test_class_agnostic_score_sums_every_object_class(tmp_path):
    """Three object classes sharing the mass: each class alone is < 0.34, but p(object) is ~0.98."""
    model = tiny_model(num_labels=3, seed=1)
    with torch.no_grad():
        model.class_predictor.weight.zero_()
        model.class_predictor.bias.copy_(torch.tensor([0.0, 0.0, 0.0, -3.0]))
    model.save_pretrained(tmp_path / "m")
    seg = make_segmenter(load_config(write_config(tmp_path, str(tmp_path / "m"), threshold=0.45)))
    frame, fused, valid, workspace = inputs()
    scores, kept, _ = seg.query_scores_and_masks(fused)
    p_object = 1 - np.exp(-3) / (3 + np.exp(-3))
    assert kept.size > 0 and np.all(scores <= p_object + 1e-6)
    assert np.all(scores[kept] >= 0.5 * p_object - 1e-6)  # mask quality is at least 0.5 where claimed
    assert seg.segment(frame, fused, valid, workspace).max() > 0


def test_saved_image_processor_is_used(checkpoint, tmp_path):
    d = tmp_path / "with-processor"
    Mask2FormerForUniversalSegmentation.from_pretrained(checkpoint).save_pretrained(d)
    Mask2FormerImageProcessor(size={"shortest_edge": 64, "longest_edge": 128}).save_pretrained(d)
    seg = make_segmenter(load_config(write_config(tmp_path, str(d))))
    assert seg.processor.size["shortest_edge"] == 64
    frame, fused, valid, workspace = inputs()
    ids = seg.segment(frame, fused, valid, workspace)
    assert ids.shape == (H, W) and ids.max() > 0 and not ids[~workspace].any()


def test_missing_or_invalid_checkpoint_gives_one_clear_line(tmp_path):
    with pytest.raises(UserError, match="mask2former_checkpoint is not set"):
        make_segmenter(load_config(write_config(tmp_path, "")))
    with pytest.raises(UserError, match=f"directory not found: {tmp_path / 'nowhere'}$"):
        make_segmenter(load_config(write_config(tmp_path, "nowhere")))
    (tmp_path / "empty").mkdir()
    with pytest.raises(UserError, match="empty has no config.json"):
        make_segmenter(load_config(write_config(tmp_path, "empty")))
    broken = tmp_path / "broken"
    tiny_model().save_pretrained(broken)
    (broken / "model.safetensors").write_bytes(b"not safetensors")
    with pytest.raises(UserError, match="broken does not load as Mask2Former") as e:
        make_segmenter(load_config(write_config(tmp_path, "broken")))
    assert "\n" not in str(e.value)


def test_checkpoint_missing_weights_is_refused(tmp_path):
    """transformers would fill the missing parameters with random values; the segmenter refuses."""
    from safetensors.torch import load_file, save_file

    d = tmp_path / "partial"
    tiny_model().save_pretrained(d)
    weights = load_file(d / "model.safetensors")
    del weights["class_predictor.weight"], weights["class_predictor.bias"]
    save_file(weights, d / "model.safetensors", metadata={"format": "pt"})
    with pytest.raises(UserError, match="partial lacks 2 of the model's weights .e.g. class_predictor.bias"):
        make_segmenter(load_config(write_config(tmp_path, "partial")))
