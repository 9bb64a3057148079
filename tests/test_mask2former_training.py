"""The paper's Mask2Former recipe on CPU with a tiny randomly initialised config: the Tversky + classification
loss, a few AdamW steps with resume, the saved directory loading through the `mask2former` backend, and the
backend's post-processing against transformers' own `post_process_instance_segmentation`."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from transformers import Mask2FormerForUniversalSegmentation, Mask2FormerImageProcessor

from core.config import CellConfig
from core.frame import Frame, Intrinsics, save_frame
from pipeline.fusion import prepare
from pipeline.segment import make_segmenter
from pipeline.segment.m2f_training import M2FSettings, m2f_config, set_loss, train_mask2former, tversky
from pipeline.segment.mask2former import Mask2FormerSegmenter
from pipeline.segment.region import mask_region
from pipeline.synthetic import synthetic_scene


def test_tversky_weighs_false_positives_more_than_false_negatives():
    target = torch.zeros(1, 100)
    target[0, :50] = 1
    exact, over, under = torch.zeros(3, 100)
    exact[:50] = 1
    over[:60] = 1  # 10 false positives
    under[:40] = 1  # 10 false negatives
    ti = tversky(torch.stack([exact, over, under]), target)[:, 0]
    assert ti[0] == pytest.approx(1.0, abs=1e-5)
    assert ti[1] == pytest.approx(50 / (50 + 0.7 * 10), abs=1e-5)
    assert ti[2] == pytest.approx(40 / (40 + 0.3 * 10), abs=1e-5)


def test_the_loss_prefers_the_right_masks_and_classes():
    gt = torch.zeros(2, 16, 16)
    gt[0, :8] = 1
    gt[1, 8:] = 1
    good_masks = torch.full((1, 5, 16, 16), -10.0)
    good_masks[0, 3][gt[0] > 0] = 10.0
    good_masks[0, 1][gt[1] > 0] = 10.0
    good_cls = torch.tensor([[[-5.0, 5.0], [5.0, -5.0], [-5.0, 5.0], [5.0, -5.0], [-5.0, 5.0]]])
    good = set_loss(good_cls, good_masks, [gt])
    swapped = set_loss(good_cls[:, [1, 0, 3, 2, 4]], good_masks, [gt])  # objects on the wrong queries
    torch.manual_seed(0)
    random = set_loss(torch.randn(1, 5, 2), torch.randn(1, 5, 16, 16), [gt])
    assert good < 0.05 and swapped > good + 0.9 and random > good + 0.5
    empty = set_loss(good_cls, good_masks, [torch.zeros(0, 16, 16)])  # no object: every query is "no object"
    assert empty > set_loss(torch.tensor([[[-5.0, 5.0]] * 5]), good_masks, [torch.zeros(0, 16, 16)])


def test_a_few_steps_of_the_papers_recipe_resume_and_load_as_the_backend(tmp_path):
    data, val = tmp_path / "train", tmp_path / "val"
    for root, seeds in ((data, range(4)), (val, range(50, 51))):
        for s in seeds:
            save_frame(synthetic_scene(4, s, width=128, height=96), root / f"frame_{s:06d}")
    out = tmp_path / "m2f"
    settings = M2FSettings(epochs=1, batch=2, size="tiny", image=(64, 96), val_frames=1)
    torch.manual_seed(0)
    before = Mask2FormerForUniversalSegmentation(m2f_config("tiny")).state_dict()
    assert train_mask2former(data, out, settings, val, progress=False, max_steps=1) == {"step": 1, "epoch": 0}
    record = train_mask2former(data, out, settings, val, progress=False)  # resumes, finishes the epoch
    assert record["epoch"] == 1 and record["step"] == 2 and "val_mask2former" in record
    assert "resumed at epoch 1, step 1 of 2" in (out / "train.log").read_text()
    assert (out / "curve.png").is_file() and (out / "checkpoint.pt").is_file()

    cfg = CellConfig()
    cfg.segmentation.backend = "mask2former"
    cfg.segmentation.mask2former_checkpoint = str(out)
    cfg.segmentation.mask2former_score_threshold = 0.0
    cfg.segmentation.min_area_px = 1
    seg = make_segmenter(cfg)
    assert isinstance(seg, Mask2FormerSegmenter) and seg.num_queries == 20
    assert seg.processor.size == {"height": 64, "width": 96}  # the training resolution, saved beside it
    trained = seg.model.state_dict()
    assert trained.keys() == before.keys()
    assert any(not torch.equal(trained[k], before[k]) for k in before)  # AdamW moved the weights
    frame = synthetic_scene(4, 7, width=128, height=96)
    prep = prepare(frame, cfg.workspace)
    ids = seg.segment(frame, prep.fused, prep.valid, prep.workspace)
    region = mask_region(prep.workspace, prep.valid)  # the workspace and its depth holes
    assert ids.shape == frame.shape and not ids[~region].any()


def test_post_processing_matches_transformers_post_process_instance_segmentation(tmp_path):
    """At 384 x 384 (transformers' post-processing works at that size) with one object class, the backend
    keeps the same queries with the same scores and the same binary masks; where masks do not overlap the
    id image is transformers' segmentation (at overlaps the backend gives the pixel to the best score)."""
    torch.manual_seed(3)
    model = Mask2FormerForUniversalSegmentation(m2f_config("tiny")).eval()
    model.save_pretrained(tmp_path / "m")
    cfg = CellConfig()
    cfg.segmentation.mask2former_checkpoint = str(tmp_path / "m")
    cfg.segmentation.mask2former_score_threshold = 0.27  # 7 of the 20 random queries pass
    cfg.segmentation.min_area_px = 1
    seg = Mask2FormerSegmenter(cfg.segmentation)
    rng = np.random.default_rng(0)
    fused = rng.uniform(0, 1, (384, 384, 3)).astype(np.float32)
    scores, kept, logits = seg.query_scores_and_masks(fused)
    assert kept.size >= 2

    processor = Mask2FormerImageProcessor(do_resize=False, size_divisor=32, do_reduce_labels=False)
    image = np.clip(np.round(fused * 255.0), 0, 255).astype(np.uint8)
    inputs = processor(images=image, return_tensors="pt", input_data_format="channels_last")
    with torch.inference_mode():
        outputs = model(pixel_values=inputs["pixel_values"])
    ref = processor.post_process_instance_segmentation(outputs, threshold=0.27, return_binary_maps=True)[0]
    ref_scores = sorted(s["score"] for s in ref["segments_info"])
    np.testing.assert_allclose(sorted(scores[kept]), ref_scores, atol=1e-4)
    ref_maps = ref["segmentation"].numpy().astype(bool)  # (N, 384, 384), one per kept query
    ours = logits > 0
    assert len(ref_maps) == len(ours)
    for m in ref_maps:
        assert any(np.array_equal(m, o) for o in ours)

    frame = Frame(
        image, np.full((384, 384), 0.5, np.float32), Intrinsics(384, 384, 300.0, 300.0, 191.5, 191.5)
    )
    ids = seg.segment(frame, fused, np.ones((384, 384), bool), np.ones((384, 384), bool))
    single = ref_maps.sum(0) == 1
    ref_ids = np.argmax(ref_maps, axis=0)
    for k in range(len(ref_maps)):  # each reference mask alone is one of our ids
        where = single & (ref_ids == k)
        if where.any():
            assert len(np.unique(ids[where])) == 1 and ids[where][0] > 0
