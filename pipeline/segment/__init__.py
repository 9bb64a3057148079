"""Class-agnostic instance segmentation behind one interface (paper: Mask Proposal).

Backends: `geometric` (weight-free, depth only; `pipeline.segment.geometric`), `learned` (a small U-Net
trained on the simulated cell; `pipeline.segment.learned`) and `mask2former` (transformers' Mask2Former
on the fused input of Eq. 1; `pipeline.segment.mask2former`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol, runtime_checkable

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


@runtime_checkable
class ReusesNormals(Protocol):
    """A segmenter that can take the pipeline's camera-frame cloud and normals (computed once per frame,
    also for Alg. 2) instead of computing them again: the `geometric` and `learned` backends."""

    def segment_reusing_normals(
        self,
        frame: Frame,
        fused: npt.NDArray[np.float32],
        valid: npt.NDArray[np.bool_],
        workspace: npt.NDArray[np.bool_],
        points_camera: npt.NDArray[np.float32],
        normals: npt.NDArray[np.float32],
        normal_ok: npt.NDArray[np.bool_],
    ) -> npt.NDArray[np.uint16]:
        """`Segmenter.segment` with the camera-frame points (H, W, 3; 0 where depth is invalid) and
        `pipeline.normals.estimate_normals`'s normals (H, W, 3) and validity."""
        ...


def make_segmenter(cfg: CellConfig) -> Segmenter:
    """The segmenter named by `cfg.segmentation.backend`; a relative checkpoint path resolves against the
    configuration file's directory (the current directory for the built-in defaults); an empty
    `learned_checkpoint` is the shipped model."""
    base_dir = Path(cfg.source).parent if cfg.source else None
    if cfg.segmentation.backend == "mask2former":
        from pipeline.segment.mask2former import Mask2FormerSegmenter

        return Mask2FormerSegmenter(cfg.segmentation, base_dir=base_dir)
    if cfg.segmentation.backend == "learned":
        from pipeline.segment.learned import LearnedSegmenter, default_checkpoint

        path = Path(cfg.segmentation.learned_checkpoint).expanduser()
        if not cfg.segmentation.learned_checkpoint:
            path = default_checkpoint()
        elif not path.is_absolute() and base_dir is not None:
            path = base_dir / path
        return LearnedSegmenter(cfg.segmentation, path)
    from pipeline.segment.geometric import GeometricSegmenter

    return GeometricSegmenter(cfg.segmentation, cfg.workspace)
