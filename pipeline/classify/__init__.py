"""Open-vocabulary classification behind one interface (paper: Object Classification).

Backends: `exemplar` (categories taught by example, no weights; `pipeline.classify.exemplar`), `clip`
(Mask-CLIP input with open_clip; `pipeline.classify.clip`) and `clip+exemplar` (both combined).
An object whose best score is below `classification.min_confidence` is labelled "unknown", never a guess.

Thread ownership: `classify` runs in the pipeline's classification thread pool, in parallel with
grasping; `teach` and `set_vocabulary` are called by the application's controller thread only.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
import numpy.typing as npt

from pipeline.config import Category, CellConfig
from pipeline.frame import Frame

UNKNOWN = "unknown"


@dataclass
class Label:
    """The label of one object."""

    label: str
    """Best category name, or "unknown" below the confidence threshold."""
    confidence: float
    """Score of the best category in [0, 1]."""
    top_k: list[tuple[str, float]] = field(default_factory=list)
    """Best categories with their probabilities, best first."""


class Classifier(Protocol):
    def classify(
        self, frame: Frame, masks: list[npt.NDArray[np.bool_]], points: npt.NDArray[np.float32]
    ) -> list[Label]:
        """One label per mask. `masks` are (H, W) booleans; `points` is the organised cloud, (H, W, 3)."""
        ...

    def set_vocabulary(self, categories: list[Category]) -> None:
        """Replace the category vocabulary (names, prompts)."""
        ...

    def teach(
        self, frame: Frame, mask: npt.NDArray[np.bool_], points: npt.NDArray[np.float32], category: str
    ) -> None:
        """Remember this object as an example of `category` (a no-op for backends that cannot learn)."""
        ...


def make_classifier(cfg: CellConfig, base_dir: Path | None = None) -> Classifier:
    """The classifier named by `cfg.classification.backend`; relative paths resolve against `base_dir`."""
    raise NotImplementedError("classification backends are filled in by pipeline.classify.*")
