"""Class-agnostic instance segmentation behind one interface (paper: Mask Proposal).

Backends: `geometric` (weight-free, depth only; `pipeline.segment.geometric`) and `mask2former`
(transformers' Mask2Former on the fused input of Eq. 1; `pipeline.segment.mask2former`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import numpy as np
import numpy.typing as npt

from core.config import CellConfig
from core.frame import Frame


class Segmenter(Protocol):
    def segment(
        self,
        frame: Frame,
        fused: npt.NDArray[np.float32],
        valid: npt.NDArray[np.bool_],
        workspace: npt.NDArray[np.bool_],
    ) -> npt.NDArray[np.uint16]:
        """Instance ids, (H, W) uint16, 0 = background.

        `fused` is Eq. 1's network input I, (H, W, 3) float32 in [0, 1]; `valid` marks pixels with a depth
        reading, (H, W); `workspace` marks valid pixels whose point lies inside the workspace box, (H, W).
        Instances are restricted to `workspace`.
        """
        ...


def make_segmenter(cfg: CellConfig) -> Segmenter:
    """The segmenter named by `cfg.segmentation.backend`; a relative checkpoint path resolves against the
    configuration file's directory (the current directory for the built-in defaults)."""
    if cfg.segmentation.backend == "mask2former":
        from pipeline.segment.mask2former import Mask2FormerSegmenter

        base_dir = Path(cfg.source).parent if cfg.source else None
        return Mask2FormerSegmenter(cfg.segmentation, base_dir=base_dir)
    from pipeline.segment.geometric import GeometricSegmenter

    return GeometricSegmenter(cfg.segmentation, cfg.workspace)
