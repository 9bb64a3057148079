"""Teaching the classifier from the simulated cell's teaching heaps (`sim.teaching`)."""

from __future__ import annotations

import numpy as np
import pytest

from core.config import CellConfig
from sim.teaching import MIN_PURITY, MIN_TEACH_PX, majority_objects, teach_from_heaps


class Recorder:
    """A classifier that only records what it is taught."""

    def __init__(self) -> None:
        self.taught: list[tuple[object, np.ndarray, str]] = []

    def teach(self, frame, mask, points, category) -> None:  # noqa: ANN001 - the Classifier protocol's
        self.taught.append((frame, mask.copy(), category))


def test_majority_objects_keeps_pure_large_segments():
    gt = np.zeros((40, 40), np.int32)
    gt[:, :20], gt[:, 20:] = 1, 2
    seg = np.zeros((40, 40), np.int32)
    seg[:, 5:25] = 3  # 800 px: 600 on object 1, 200 on object 2 (75 % object 1)
    seg[:, 30:] = 4  # 400 px, all object 2, half of them without depth
    seg[:20, :5] = 5  # 100 px on object 1: too small
    valid = np.ones((40, 40), bool)
    valid[20:, 30:] = False
    everywhere = np.ones_like(valid)
    assert majority_objects(gt, seg, valid) == {3: 1}
    assert majority_objects(gt, seg, everywhere) == {3: 1, 4: 2}
    assert majority_objects(gt, seg, everywhere, min_purity=0.8) == {4: 2}
    assert majority_objects(gt, seg, everywhere, min_px=50) == {3: 1, 4: 2, 5: 1}
    gt[:, :20] = 0  # segment 3 is now 600 px of background and 200 of object 2
    assert majority_objects(gt, seg, everywhere) == {4: 2}  # the background is never the majority


def test_teaching_from_the_segmenter_teaches_its_masks_under_the_majority_category():
    """On the simulated teaching heaps, `segmenter` teaches the masks the cell's own segmenter cuts, each
    under the category of the object covering most of it; toys are taught by their parts."""
    cfg = CellConfig()
    rec = Recorder()
    n = teach_from_heaps(cfg, rec, masks="segmenter", heaps=1)  # type: ignore[arg-type]
    assert n == len(rec.taught) >= 30
    parts = 0
    for frame, mask, category in rec.taught:
        ids, counts = np.unique(frame.gt_masks[mask], return_counts=True)
        majority = int(ids[np.argmax(counts)])
        assert majority != 0 and counts.max() >= MIN_PURITY * mask.sum()
        assert np.count_nonzero(mask & frame.valid) >= MIN_TEACH_PX
        assert category == frame.gt_objects[str(majority)]["category"]
        whole = frame.gt_masks == majority
        parts += category == "toy" and mask.sum() < 0.8 * whole.sum()
    assert parts >= 1  # a toy cut at a crease is taught as a toy

    both = Recorder()
    n_objects = teach_from_heaps(cfg, Recorder(), masks="objects", heaps=1)  # type: ignore[arg-type]
    assert teach_from_heaps(cfg, both, masks="both", heaps=1) == n_objects + n  # type: ignore[arg-type]
    two = Recorder()
    assert teach_from_heaps(cfg, two, masks="objects", heaps=2) > n_objects  # type: ignore[arg-type]
    assert len({id(f) for f, _, _ in two.taught}) == 6  # two heaps per level, each its own frame
    with pytest.raises(ValueError, match="masks"):
        teach_from_heaps(cfg, both, masks="parts")  # type: ignore[arg-type]
