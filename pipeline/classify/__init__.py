"""Open-vocabulary classification behind one interface (paper: Object Classification).

Backends: `exemplar` (categories taught by example, no weights; `pipeline.classify.exemplar`), `clip`
(Mask-CLIP with open_clip, optionally with tuned mask prompts; `pipeline.classify.clip`,
`pipeline.classify.mask_prompts`) and `clip+exemplar` (both combined). `pipeline.classify.train` tunes the
prompts on a mask-category folder (`pipeline.classify.dataset`).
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

from core.config import Category, CellConfig
from core.frame import Frame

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

    def set_vocabulary(self, categories: list[Category], renames: dict[str, str] | None = None) -> None:
        """Replace the category vocabulary (names, prompts).

        `renames` maps old names to new ones, so what a backend learned about a category follows its new
        name; what it learned about a category absent from the new vocabulary is dropped.
        """
        ...

    def teach(
        self, frame: Frame, mask: npt.NDArray[np.bool_], points: npt.NDArray[np.float32], category: str
    ) -> None:
        """Remember this object as an example of `category` (a no-op for backends that cannot learn)."""
        ...


def resolve_path(path: str, cfg: CellConfig, base_dir: Path | None) -> Path:
    """A configured path: absolute as given; relative to `base_dir`, else to the configuration file's
    directory, else to the current directory."""
    p = Path(path).expanduser()
    if p.is_absolute():
        return p
    if base_dir is None:
        base_dir = Path(cfg.source).parent if cfg.source else Path.cwd()
    return base_dir / p


def make_classifier(cfg: CellConfig, base_dir: Path | None = None) -> Classifier:
    """The classifier named by `cfg.classification.backend`; relative paths resolve against `base_dir`
    (default: the configuration file's directory, or the current directory for the built-in defaults).

    Raises UserError (one line) for a missing or unreadable checkpoint, mask prompts file or exemplar
    store, and for a device this machine does not have.
    """
    c = cfg.classification
    categories = cfg.vocabulary.categories
    exemplar = None
    if c.backend in ("exemplar", "clip+exemplar"):
        from pipeline.classify.exemplar import ExemplarClassifier

        exemplar = ExemplarClassifier(c, categories, resolve_path(c.exemplar_file, cfg, base_dir))
        if c.backend == "exemplar":
            return exemplar
    from pipeline.classify.clip import ClipClassifier, CombinedClassifier, load_clip

    clip = ClipClassifier(c, categories, load_clip(cfg, base_dir))
    if exemplar is None:
        return clip
    return CombinedClassifier(clip, exemplar, c.exemplar_weight)
