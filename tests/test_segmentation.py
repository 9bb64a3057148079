"""The weight-free geometric segmenter on sparse synthetic bins: the paper's +-20 % area rule."""

from __future__ import annotations

import numpy as np
import pytest

from core.config import CellConfig
from pipeline.fusion import prepare
from pipeline.metrics import segmentation_counts
from pipeline.segment import make_segmenter
from pipeline.segment.geometric import GeometricSegmenter
from pipeline.synthetic import synthetic_scene

CFG = CellConfig()


def segment(frame):
    prep = prepare(frame, CFG.workspace)
    seg = make_segmenter(CFG)
    assert isinstance(seg, GeometricSegmenter)
    return seg.segment(frame, prep.fused, prep.valid, prep.workspace), prep


def test_sparse_bins_beat_ninety_percent():
    good = total = 0
    for seed in (11, 12, 13):
        frame = synthetic_scene(8, seed)
        labels, _ = segment(frame)
        n_s, n_o = segmentation_counts(frame.gt_masks, labels, CFG.segmentation.min_area_px)
        good += n_s
        total += n_o
    assert total >= 22  # (a few objects may be hidden below the size limit)
    assert good / total > 0.9


def test_masks_stay_inside_the_workspace_and_off_the_floor():
    frame = synthetic_scene(6, 21)
    labels, prep = segment(frame)
    assert labels.dtype == np.uint16 and labels.shape == frame.shape
    assert labels.max() >= 5
    assert not np.any(labels[~prep.workspace])
    # No mask is the floor: almost every labelled pixel is an object pixel of the ground truth.
    assert np.mean(frame.gt_masks[labels > 0] > 0) > 0.97
    # Ids are 1..K with every mask at least min_area_px large.
    ids, counts = np.unique(labels[labels > 0], return_counts=True)
    np.testing.assert_array_equal(ids, np.arange(1, len(ids) + 1))
    assert counts.min() >= CFG.segmentation.min_area_px


@pytest.mark.parametrize("seed", [31])
def test_stacked_box_is_its_own_mask(seed):
    # A small box lying on a large one: the depth jump separates them.
    from perception_helpers import box, scene

    frame = scene(box(0.0, 0.0, 0.16, 0.12, 0.04), box(0.02, 0.01, 0.06, 0.05, 0.03, z0=0.04), small=False)
    labels, _ = segment(frame)
    n_s, n_o = segmentation_counts(frame.gt_masks, labels, CFG.segmentation.min_area_px)
    assert (n_s, n_o) == (2, 2)


def test_bin_walls_inside_the_workspace_are_not_objects():
    # A workspace box reaching 5 mm past the bin's walls (at x = +-0.30, y = +-0.20) holds the walls'
    # inner faces; the segmenter drops them (steep normals, next to a side face).
    from perception_helpers import box, scene

    cfg = CellConfig()
    cfg.workspace.min = (-0.305, -0.205, -0.01)
    cfg.workspace.max = (0.305, 0.205, 0.30)
    frame = scene(box(0.0, 0.0, 0.10, 0.08, 0.05), box(0.2, 0.1, 0.06, 0.06, 0.04), small=False)
    prep = prepare(frame, cfg.workspace)
    assert np.any(prep.workspace & (frame.gt_masks == 0) & (np.abs(prep.points[..., 0]) > 0.295))
    labels = GeometricSegmenter(cfg.segmentation, cfg.workspace).segment(
        frame, prep.fused, prep.valid, prep.workspace
    )
    assert labels.max() == 2
    assert np.mean(frame.gt_masks[labels > 0] > 0) > 0.97
    assert segmentation_counts(frame.gt_masks, labels, cfg.segmentation.min_area_px) == (2, 2)
