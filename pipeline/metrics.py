"""Perception metrics against ground truth: the paper's segmentation rate (sr).

A true object counts as segmented when the predicted mask that overlaps it best has IoU >= 0.5 with it
and an area within +-20 % of its visible area (the paper's rule); objects with fewer than `min_area`
visible pixels are not counted. Used by `seg2grasp bench` (per frame, in the simulated cell) and
`seg2grasp bench-perception --quality` (synthetic bins). Pure functions: any thread.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt


def segmentation_counts(
    gt: npt.NDArray[np.uint16], pred: npt.NDArray[np.integer], min_area: int
) -> tuple[int, int]:
    """(N_s, N_o) of a frame: visible true objects (>= min_area px), those segmented (IoU >= 0.5, +-20 %)."""
    gt = gt.astype(np.int64).ravel()
    pr = np.asarray(pred, np.int64).ravel()
    gt_ids, gt_area = np.unique(gt, return_counts=True)
    pr_ids, pr_area = np.unique(pr, return_counts=True)
    pr_area_of = dict(zip(pr_ids.tolist(), pr_area.tolist(), strict=True))
    pair, inter = np.unique(gt * (1 << 20) + pr, return_counts=True)
    best: dict[int, tuple[float, int]] = {}
    for key, n in zip(pair.tolist(), inter.tolist(), strict=True):
        g, p = key >> 20, key & ((1 << 20) - 1)
        if g == 0 or p == 0:
            continue
        a_g = int(gt_area[np.searchsorted(gt_ids, g)])
        iou = n / (a_g + pr_area_of[p] - n)
        if iou > best.get(g, (0.0, 0))[0]:
            best[g] = (iou, p)
    n_o = n_s = 0
    for g, a in zip(gt_ids.tolist(), gt_area.tolist(), strict=True):
        if g == 0 or a < min_area:
            continue
        n_o += 1
        iou, p = best.get(g, (0.0, 0))
        if iou >= 0.5 and abs(pr_area_of[p] - a) <= 0.2 * a:
            n_s += 1
    return n_s, n_o
