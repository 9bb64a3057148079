"""Categories taught by example: the weight-free `exemplar` classifier.

An operator assigns a category to an object (`teach`); later objects are labelled by their nearest taught
example in a descriptor space that needs no network:

- colour: a histogram of the masked pixels in HSV. Chromatic pixels (saturation >= 0.2 and value >= 0.15)
  fall into 16 hue x 2 saturation bins, the rest into 4 achromatic value bins; the hue bins are smoothed
  circularly by (1/4, 1/2, 1/4) so a small hue shift moves mass to a neighbour bin. Distance: Hellinger,
  in [0, 1].
- metric size: the two largest extents of the object's points along their principal axes (5th to 95th
  percentile, metres). Distance: the mean |log ratio| over log 2, clipped to 1 (twice the size: 1).
- shape: planarity 1 - lambda_3 / lambda_2 of the points' covariance (1 for a flat face), and the
  bendedness |k| * r of the two principal curvatures k of a quadric z = a u^2 + b uv + c v^2 + d u + e v + f
  fitted in the principal frame, r being a quarter of the summed extents (0 for a plane, about 1 for a
  ball's cap, (1, 0) for a lying cylinder). Distance: the mean absolute difference of the three numbers,
  bendedness clipped to [0, 2], the result clipped to 1.

The total distance is 0.5 colour + 0.3 size + 0.2 shape, in [0, 1]. Confidence is open-set: each taught
category k scores s_k = exp(-d_k / TAU), d_k the distance to its nearest example, and an implicit
"novel" option scores s_0 = exp(-NOVELTY / TAU); p_k = s_k / (s_0 + sum_j s_j). An exact match to one
taught category gets p = 1 / (1 + e^-3) = 0.95; an object NOVELTY (0.3) away from everything gets 0.5 or
less; two equally near categories split their mass. `1 - sum_k p_k` is the probability that the object is
none of the taught categories (`novel_mass`); the combined `clip+exemplar` backend hands that mass to CLIP.

Store: a JSON file (`classification.exemplar_file`) written atomically (temporary file in the same folder,
fsync, rename) after every change, so a crash leaves the old or the new store, never half of one.

Thread ownership: `classify` runs in the pipeline's classification thread pool (several at once);
`teach`, `set_vocabulary` and `rename` are called by the application's controller thread. One lock guards
the example list; `classify` works on a snapshot taken under it.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import threading
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from pipeline.classify import UNKNOWN, Label
from pipeline.config import Category, ClassificationConfig
from pipeline.errors import UserError
from pipeline.frame import Frame

STORE_VERSION = 1
HUE_BINS = 16
SAT_BINS = 2
GREY_BINS = 4
HIST_BINS = HUE_BINS * SAT_BINS + GREY_BINS
MIN_POINTS = 20
"""Fewer valid points than this in a mask: no descriptor (classified "unknown", cannot be taught)."""
WEIGHTS = {"colour": 0.5, "size": 0.3, "shape": 0.2}
TAU = 0.1
"""Distance scale of the similarity exp(-d / TAU)."""
NOVELTY = 0.3
"""Distance at which a taught category and "none of them" are equally likely."""
MAX_FIT_POINTS = 4000


@dataclass(frozen=True)
class Descriptor:
    """The weight-free description of one object."""

    hist: tuple[float, ...]
    """Normalised HSV histogram, HIST_BINS values summing to 1."""
    extents: tuple[float, float]
    """Largest and second-largest extent along the principal axes, metres."""
    planarity: float
    """1 - lambda_3 / lambda_2 of the point covariance, in [0, 1]."""
    bend: tuple[float, float]
    """Dimensionless principal curvatures |k| * r, larger first."""

    def to_json(self) -> dict[str, Any]:
        return {
            "hist": list(self.hist),
            "extents": list(self.extents),
            "planarity": self.planarity,
            "bend": list(self.bend),
        }

    @staticmethod
    def from_json(d: dict[str, Any]) -> Descriptor:
        hist = tuple(float(v) for v in d["hist"])
        extents = tuple(float(v) for v in d["extents"])
        bend = tuple(float(v) for v in d["bend"])
        if len(hist) != HIST_BINS or len(extents) != 2 or len(bend) != 2:
            raise ValueError("descriptor has the wrong number of values")
        return Descriptor(hist, (extents[0], extents[1]), float(d["planarity"]), (bend[0], bend[1]))


@dataclass(frozen=True)
class Example:
    """One taught object."""

    category: str
    descriptor: Descriptor
    taught_at: str
    """ISO 8601 UTC time of the teaching."""
    source: str = ""
    """Where the frame came from (its directory), if known."""


def colour_histogram(color: npt.NDArray[np.uint8], mask: npt.NDArray[np.bool_]) -> npt.NDArray[np.float64]:
    """HSV histogram of the masked pixels of an RGB image (H, W, 3) uint8; (HIST_BINS,) summing to 1."""
    px = color[mask]
    if px.shape[0] == 0:
        return np.full(HIST_BINS, 1.0 / HIST_BINS)
    hsv = cv2.cvtColor(px.reshape(-1, 1, 3), cv2.COLOR_RGB2HSV_FULL).reshape(-1, 3).astype(np.float64)
    h, s, v = hsv[:, 0] / 256.0, hsv[:, 1] / 255.0, hsv[:, 2] / 255.0
    chroma = (s >= 0.2) & (v >= 0.15)
    hb = np.minimum((h * HUE_BINS).astype(int), HUE_BINS - 1)
    sb = np.minimum(((s - 0.2) / 0.8 * SAT_BINS).astype(int), SAT_BINS - 1)
    hs = np.zeros((SAT_BINS, HUE_BINS))
    np.add.at(hs, (sb[chroma], hb[chroma]), 1.0)
    hs = 0.5 * hs + 0.25 * np.roll(hs, 1, axis=1) + 0.25 * np.roll(hs, -1, axis=1)
    grey = np.bincount(np.minimum((v[~chroma] * GREY_BINS).astype(int), GREY_BINS - 1), minlength=GREY_BINS)
    hist = np.concatenate([hs.ravel(), grey.astype(np.float64)])
    return hist / hist.sum()


def describe(frame: Frame, mask: npt.NDArray[np.bool_], points: npt.NDArray[np.float32]) -> Descriptor | None:
    """The descriptor of one object: `mask` (H, W) bool, `points` the organised cloud (H, W, 3), metres.

    Returns None when the mask has fewer than MIN_POINTS pixels with a depth reading.
    """
    sel = mask & frame.valid & np.all(np.isfinite(points), axis=-1)
    pts = points[sel].astype(np.float64)
    if pts.shape[0] < MIN_POINTS:
        return None
    hist = colour_histogram(frame.color, sel)
    if pts.shape[0] > MAX_FIT_POINTS:
        idx = np.random.default_rng(0).choice(pts.shape[0], MAX_FIT_POINTS, replace=False)
        pts = pts[idx]
    centred = pts - pts.mean(axis=0)
    evals, evecs = np.linalg.eigh(centred.T @ centred / pts.shape[0])
    evals, evecs = evals[::-1], evecs[:, ::-1]  # descending: two in-surface axes, then the normal
    local = centred @ evecs
    lo, hi = np.percentile(local[:, :2], [5, 95], axis=0)
    extents = np.maximum(hi - lo, 1e-4)
    planarity = float(np.clip(1.0 - evals[2] / max(evals[1], 1e-12), 0.0, 1.0))
    u, v, w = local[:, 0], local[:, 1], local[:, 2]
    design = np.stack([u * u, u * v, v * v, u, v, np.ones_like(u)], axis=1)
    coef, *_ = np.linalg.lstsq(design, w, rcond=None)
    hessian = np.array([[2 * coef[0], coef[1]], [coef[1], 2 * coef[2]]])
    k = np.sort(np.abs(np.linalg.eigvalsh(hessian)))[::-1]
    r = float(extents.sum()) / 4.0
    bend = np.clip(k * r, 0.0, 2.0)
    return Descriptor(
        tuple(float(x) for x in hist),
        (float(extents[0]), float(extents[1])),
        planarity,
        (float(bend[0]), float(bend[1])),
    )


def _pack(descs: list[Descriptor]) -> tuple[npt.NDArray[np.float64], ...]:
    """Descriptors as arrays: histograms (E, HIST_BINS), extents (E, 2), shape numbers (E, 3)."""
    return (
        np.array([d.hist for d in descs], np.float64).reshape(len(descs), HIST_BINS),
        np.array([d.extents for d in descs], np.float64).reshape(len(descs), 2),
        np.array([(d.planarity, *d.bend) for d in descs], np.float64).reshape(len(descs), 3),
    )


def distances(a: Descriptor, examples: tuple[npt.NDArray[np.float64], ...]) -> npt.NDArray[np.float64]:
    """Weighted descriptor distance in [0, 1] (0: identical) from `a` to each of E examples packed by
    `_pack`; (E,)."""
    (ha,), (ea,), (sa,) = _pack([a])
    hist, ext, shape = examples
    bc = np.sqrt(hist * ha).sum(axis=1)
    d_colour = np.sqrt(np.maximum(0.0, 1.0 - bc))
    d_size = np.minimum(1.0, np.abs(np.log(ext / ea)).mean(axis=1) / math.log(2.0))
    d_shape = np.minimum(1.0, np.abs(shape - sa).mean(axis=1))
    return WEIGHTS["colour"] * d_colour + WEIGHTS["size"] * d_size + WEIGHTS["shape"] * d_shape


class ExemplarClassifier:
    """Nearest taught example per category, with an open-set confidence (see the module docstring)."""

    def __init__(self, cfg: ClassificationConfig, categories: list[Category], store_path: Path) -> None:
        self.min_confidence = cfg.min_confidence
        self.top_k = cfg.top_k
        self.store_path = store_path
        self._lock = threading.Lock()
        self._vocabulary = [c.name for c in categories]
        self._examples = self._load()

    # -- store ---------------------------------------------------------------------------------------

    def _load(self) -> list[Example]:
        p = self.store_path
        if not p.exists():
            return []
        try:
            data = json.loads(p.read_text())
            if not isinstance(data, dict) or data.get("version") != STORE_VERSION:
                raise ValueError(f"expected an object with version {STORE_VERSION}")
            return [
                Example(
                    str(e["category"]),
                    Descriptor.from_json(e["descriptor"]),
                    str(e.get("taught_at", "")),
                    str(e.get("source", "")),
                )
                for e in data["examples"]
            ]
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise UserError(f"{p}: not a readable exemplar store ({e})") from None

    def _save(self, examples: list[Example]) -> None:
        """Write the store atomically: a temporary file beside it, fsync, then one rename.

        Raises UserError (one line) when it cannot be written; the old store is then left as it was.
        """
        p = self.store_path
        data = {
            "version": STORE_VERSION,
            "examples": [
                {
                    "category": e.category,
                    "taught_at": e.taught_at,
                    "source": e.source,
                    "descriptor": e.descriptor.to_json(),
                }
                for e in examples
            ],
        }
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
        except OSError as e:
            raise UserError(f"{p}: cannot write the exemplar store: {e.strerror or e}") from None
        try:
            with os.fdopen(fd, "w") as fh:
                json.dump(data, fh, indent=1)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, p)
        except OSError as e:
            Path(tmp).unlink(missing_ok=True)
            raise UserError(f"{p}: cannot write the exemplar store: {e.strerror or e}") from None
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    # -- the Classifier protocol -------------------------------------------------------------------

    @property
    def examples(self) -> list[Example]:
        """A copy of every stored example (also those of categories outside the current vocabulary)."""
        with self._lock:
            return list(self._examples)

    def counts(self) -> dict[str, int]:
        """Number of usable examples per vocabulary category."""
        with self._lock:
            return {n: sum(e.category == n for e in self._examples) for n in self._vocabulary}

    def teach(
        self, frame: Frame, mask: npt.NDArray[np.bool_], points: npt.NDArray[np.float32], category: str
    ) -> None:
        """Store this object as an example of `category` and persist the store. Controller thread only.

        Raises UserError for a category outside the vocabulary or a mask with too few depth readings.
        """
        with self._lock:
            vocabulary = list(self._vocabulary)
        if category not in vocabulary:
            raise UserError(f"unknown category {category!r}; the vocabulary is: {', '.join(vocabulary)}")
        desc = describe(frame, mask, points)
        if desc is None:
            raise UserError(
                f"cannot teach {category!r}: the object has fewer than {MIN_POINTS} pixels with depth"
            )
        ex = Example(
            category, desc, datetime.now(UTC).isoformat(timespec="seconds"), str(frame.meta.get("path", ""))
        )
        with self._lock:
            examples = [*self._examples, ex]
            self._save(examples)
            self._examples = examples

    def set_vocabulary(self, categories: list[Category], renames: dict[str, str] | None = None) -> None:
        """Replace the vocabulary. Controller thread only.

        `renames` maps old names to new ones: their examples move to the new name first. Then examples of
        every category that is not in the new vocabulary are dropped, and the store is rewritten.
        """
        names = [c.name for c in categories]
        with self._lock:
            renames = renames or {}
            examples = [
                Example(renames.get(e.category, e.category), e.descriptor, e.taught_at, e.source)
                for e in self._examples
            ]
            examples = [e for e in examples if e.category in names]
            if examples != self._examples:
                self._save(examples)
            self._examples = examples
            self._vocabulary = names

    def rename(self, old: str, new: str) -> None:
        """Rename one category, keeping its examples. Controller thread only."""
        with self._lock:
            if old not in self._vocabulary:
                raise UserError(f"unknown category {old!r}")
            if new in self._vocabulary:
                raise UserError(f"category {new!r} already exists")
            names = [new if n == old else n for n in self._vocabulary]
        self.set_vocabulary([Category(n) for n in names], renames={old: new})

    def probabilities(
        self, frame: Frame, masks: list[npt.NDArray[np.bool_]], points: npt.NDArray[np.float32]
    ) -> tuple[list[str], npt.NDArray[np.float64]]:
        """The vocabulary and open-set probabilities over it, (N objects, K categories).

        A row sums to at most 1; the rest is the probability that the object is none of the taught
        categories. Categories without examples get 0. Any thread.
        """
        with self._lock:
            vocabulary = list(self._vocabulary)
            examples = [e for e in self._examples if e.category in vocabulary]
        out = np.zeros((len(masks), len(vocabulary)))
        if not examples:
            return vocabulary, out
        cat_index = np.array([vocabulary.index(e.category) for e in examples])
        taught = np.unique(cat_index)
        packed = _pack([e.descriptor for e in examples])
        s_novel = math.exp(-NOVELTY / TAU)
        for i, mask in enumerate(masks):
            desc = describe(frame, mask, points)
            if desc is None:
                continue
            d = distances(desc, packed)
            d_cat = np.array([d[cat_index == k].min() for k in taught])
            s = np.exp(-d_cat / TAU)
            out[i, taught] = s / (s_novel + s.sum())
        return vocabulary, out

    def classify(
        self, frame: Frame, masks: list[npt.NDArray[np.bool_]], points: npt.NDArray[np.float32]
    ) -> list[Label]:
        """One label per mask ((H, W) bool); `points` is the organised cloud (H, W, 3). Any thread."""
        vocabulary, probs = self.probabilities(frame, masks, points)
        return [labels_from_probabilities(row, vocabulary, self.min_confidence, self.top_k) for row in probs]


def labels_from_probabilities(
    probs: npt.NDArray[np.float64], vocabulary: list[str], min_confidence: float, top_k: int
) -> Label:
    """A Label from one probability row (K,) over `vocabulary`: "unknown" when the best is below the
    threshold (its confidence is still the best probability), top-k best first (zeros left out)."""
    if probs.size == 0:
        return Label(UNKNOWN, 0.0, [])
    order = np.argsort(-probs, kind="stable")
    top = [(vocabulary[j], float(probs[j])) for j in order[:top_k] if probs[j] > 0]
    best = float(probs[order[0]])
    label = vocabulary[order[0]] if best >= min_confidence and best > 0 else UNKNOWN
    return Label(label, best, top)
