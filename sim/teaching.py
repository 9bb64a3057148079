"""Teaching the classifier from the simulated cell: the visible objects of seeded teaching heaps, under
their true categories, as an integrator would teach a real cell by example.

Which masks are taught (`classification.sim_teach_masks`):
- objects: each visible object's true (ground-truth) mask, the whole object;
- segmenter: the masks the cell's own segmenter cuts from the teaching frame (`Pipeline.segment`), each
  under the category of the object covering most of it (`majority_objects`). The geometric segmenter cuts
  a toy at its concave creases and a bottle's neck at its depth step, and the classifier is later shown
  those parts, not whole objects: teaching the parts teaches what will be seen;
- both: the two together.

`classification.sim_teach_heaps` heaps are built per level, seeds TEACH_SEED, TEACH_SEED + 1, ...

Used by the bench (`sim.bench.Bench`, before its sets) and by `seg2grasp serve` on a simulated cell whose
exemplar store is empty. The teaching seeds are never benchmark seeds. Runs on the caller's thread (it
builds and closes its own `SimCell`s and `Pipeline`s).
"""

from __future__ import annotations

import copy
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from core.config import CellConfig, WorkspaceConfig
from pipeline.classify import Classifier
from pipeline.fusion import prepare

if TYPE_CHECKING:
    from core.frame import Frame

TEACH_SEED = 900_000
"""Seed of the first teaching heap: never a benchmark seed."""
MIN_TEACH_PX = 400
"""A mask is taught only with at least this many pixels with depth."""
MIN_PURITY = 0.65
"""A segmented mask is taught only when one object covers at least this share of its pixels."""


def majority_objects(
    gt_masks: npt.NDArray[np.integer],
    labels: npt.NDArray[np.integer],
    valid: npt.NDArray[np.bool_],
    min_px: int = MIN_TEACH_PX,
    min_purity: float = MIN_PURITY,
) -> dict[int, int]:
    """Segment id -> the ground-truth object id covering most of it, for every segmented mask (`labels`,
    0 = background) with at least `min_px` pixels with depth whose majority object covers at least
    `min_purity` of its pixels (the background, ground-truth id 0, is never a majority object)."""
    seg = labels.ravel().astype(np.int64)
    gt = gt_masks.ravel().astype(np.int64)
    inside = seg != 0
    area = np.bincount(seg[inside], minlength=int(seg.max(initial=0)) + 1)
    with_depth = np.bincount(seg[inside & valid.ravel()], minlength=area.size)
    on_object = inside & (gt != 0)
    width = int(gt.max(initial=0)) + 1
    pairs, counts = np.unique(seg[on_object] * width + gt[on_object], return_counts=True)
    out: dict[int, int] = {}
    best: dict[int, int] = {}
    for pair, n in zip(pairs.tolist(), counts.tolist(), strict=True):
        s, g = divmod(pair, width)
        if n > best.get(s, 0):
            best[s], out[s] = n, g
    return {s: g for s, g in out.items() if with_depth[s] >= min_px and best[s] >= min_purity * area[s]}


def segmented_examples(
    frame: Frame, labels: npt.NDArray[np.integer]
) -> list[tuple[npt.NDArray[np.bool_], str]]:
    """(mask, true category) of every segmented mask of `frame` that `majority_objects` keeps."""
    assert frame.gt_masks is not None and frame.gt_objects is not None
    majority = majority_objects(frame.gt_masks, labels, frame.valid)
    return [(labels == s, frame.gt_objects[str(g)]["category"]) for s, g in sorted(majority.items())]


def object_masks(frame: Frame) -> list[tuple[str, npt.NDArray[np.bool_]]]:
    """(object id, true mask) of every object of `frame` with at least MIN_TEACH_PX pixels with depth."""
    assert frame.gt_masks is not None and frame.gt_objects is not None
    out = []
    for oid in frame.gt_objects:
        mask = frame.gt_masks == int(oid)
        if np.count_nonzero(mask & frame.valid) >= MIN_TEACH_PX:
            out.append((oid, mask))
    return out


def segment_heap(
    cfg: CellConfig, frame: Frame, workspace: WorkspaceConfig, classifier: Classifier
) -> npt.NDArray[np.integer]:
    """The cell's own segmenter's instance ids for a simulated frame, with its bin's `workspace` box (as
    the bench segments it)."""
    from pipeline.run import Pipeline

    seg_cfg = copy.deepcopy(cfg)
    seg_cfg.workspace = workspace
    with Pipeline(seg_cfg, classifier=classifier) as pipe:
        return pipe.segment(frame)


def teach_from_heaps(
    cfg: CellConfig,
    classifier: Classifier,
    seed: int = TEACH_SEED,
    masks: str | None = None,
    heaps: int | None = None,
) -> int:
    """Teach `classifier` the visible objects of `heaps` simulated teaching heaps per level (seeds `seed`,
    `seed + 1`, ...) under their ground-truth categories; `masks` says which masks ("objects",
    "segmenter", "both"; see the module docstring). Both default to `cfg.classification`'s. Returns the
    number of examples taught. Used by the bench and by the dashboard on a simulated cell whose
    classifier has not been taught yet."""
    from sim.cell import render_heap

    masks = masks or cfg.classification.sim_teach_masks
    heaps = heaps or cfg.classification.sim_teach_heaps
    if masks not in ("objects", "segmenter", "both"):
        raise ValueError(f"masks must be objects, segmenter or both, not {masks!r}")
    taught = 0
    for level in ("easy", "medium", "hard"):
        for heap in range(heaps):
            frame, workspace = render_heap(cfg, level, seed + heap)
            prep = prepare(frame, workspace)
            assert frame.gt_masks is not None and frame.gt_objects is not None
            examples: list[tuple[npt.NDArray[np.bool_], str]] = []
            if masks in ("objects", "both"):
                examples += [(m, frame.gt_objects[oid]["category"]) for oid, m in object_masks(frame)]
            if masks in ("segmenter", "both"):
                examples += segmented_examples(frame, segment_heap(cfg, frame, workspace, classifier))
            for mask, category in examples:
                try:
                    classifier.teach(frame, mask, prep.points, category)
                    taught += 1
                except Exception:  # noqa: BLE001 - a mask the classifier cannot describe is skipped
                    continue
    return taught
