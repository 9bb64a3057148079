"""Teaching the classifier from the simulated cell: every visible object of seeded teaching heaps, under its
true category, as an integrator would teach a real cell by example.

Used by the bench (`sim.bench.Bench`, before its sets) and by `seg2grasp serve` on a simulated cell whose
exemplar store is empty. The teaching seed is never a benchmark seed. Runs on the caller's thread (it
builds and closes its own `SimCell`s).
"""

from __future__ import annotations

import numpy as np

from core.config import CellConfig
from pipeline.classify import Classifier
from pipeline.fusion import prepare

TEACH_SEED = 900_000
"""Seed of the teaching heaps: never a benchmark seed."""


def teach_from_heaps(cfg: CellConfig, classifier: Classifier, seed: int = TEACH_SEED) -> int:
    """Teach every visible object of one simulated teaching heap per level (seed `seed`) to `classifier`,
    under its ground-truth category; returns the number of examples taught. Used by the bench and by the
    dashboard on a simulated cell whose classifier has not been taught yet."""
    from sim.cell import SimCell

    taught = 0
    for level in ("easy", "medium", "hard"):
        cell = SimCell(cfg, level, seed, time_scale=0.0)
        try:
            frame = cell.render()
            prep = prepare(frame, cell.workspace())
            assert frame.gt_masks is not None and frame.gt_objects is not None
            for oid, info in frame.gt_objects.items():
                mask = frame.gt_masks == int(oid)
                if np.count_nonzero(mask & frame.valid) < 400:
                    continue
                try:
                    classifier.teach(frame, mask, prep.points, info["category"])
                    taught += 1
                except Exception:  # noqa: BLE001 - a mask the classifier cannot describe is skipped
                    continue
        finally:
            cell.close()
    return taught
