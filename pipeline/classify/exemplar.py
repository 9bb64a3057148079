"""Categories taught by example: the weight-free `exemplar` classifier.

An operator assigns a category to an object (`teach`); later objects are labelled by their nearest taught
example in a descriptor space that needs no network:

- colour: a histogram of the masked pixels in HSV. Chromatic pixels (saturation >= 0.2 and value >= 0.15)
  fall into 16 hue x 2 saturation bins, the rest into 4 achromatic value bins; the hue bins are smoothed
  circularly by (1/4, 1/2, 1/4) so a small hue shift moves mass to a neighbour bin. Distance: Hellinger,
  in [0, 1].
- metric size: the two largest extents of the object's points along their principal axes (5th to 95th
  percentile, metres). Distance: the mean |log ratio| over log 2, clipped to 1 (twice the size: 1).
- shape: planarity 1 - lambda_3 / lambda_2 of the points' covariance (1 for a flat face); the
  bendedness |k| * r of the two principal curvatures k of a quadric z = a u^2 + b uv + c v^2 + d u + e v + f
  fitted in the principal frame, r being a quarter of the summed extents (0 for a plane, about 1 for a
  ball's cap, (2, 0) for a lying can), clipped to [0, 2]; and the plane fraction, the share of points
  within 3 mm of the best plane of a small seeded RANSAC (1 for a box's top face). Distance: the mean
  absolute difference of the four numbers, clipped to 1.

Distances combine with feature weights, and confidences follow an open-set rule, both calibrated on the
taught examples (`calibrate`): a feature weighs its prior (0.5 colour, 0.3 size, 0.2 shape) times how well
it separates the taught categories (so colour that does not follow the category drops out); category k
scores s_k = exp(-d_k / tau), d_k the distance to its nearest example, and an implicit "none of them"
option scores exp(-novelty / tau); p_k = s_k / (exp(-novelty / tau) + sum_j s_j). `novelty` comes from
the taught examples' distances to their nearest sibling and `tau` maximises the leave-one-out likelihood.
Until at least MIN_CALIBRATION examples have a sibling, the priors and tau = 0.1, novelty = 0.3 hold: an
exact match to one taught category then gets 1 / (1 + e^-3) = 0.95, an object 0.3 away from everything
0.5 or less, and two equally near categories split their mass. `1 - sum_k p_k` is the probability that the
object is none of the taught categories; the combined `clip+exemplar` backend hands that mass to CLIP.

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

from core.config import Category, ClassificationConfig
from core.errors import UserError
from core.frame import Frame
from pipeline.classify import UNKNOWN, Label

STORE_VERSION = 1
HUE_BINS = 16
SAT_BINS = 2
GREY_BINS = 4
HIST_BINS = HUE_BINS * SAT_BINS + GREY_BINS
MIN_POINTS = 20
"""Fewer valid points than this in a mask: no descriptor (classified "unknown", cannot be taught)."""
FEATURES = ("colour", "size", "shape")
PRIOR_WEIGHTS = {"colour": 0.5, "size": 0.3, "shape": 0.2}
"""Feature weights before anything is learned (see `calibrate`)."""
NOVELTY_MARGIN = 1.5
NOVELTY_MIN, NOVELTY_MAX = 0.15, 0.5
"""The calibrated novelty distance: NOVELTY_MARGIN x the 95th percentile of the taught examples' distances
to their nearest sibling, within this range (a handful of examples understates a category's spread)."""
TAU_GRID = np.geomspace(0.02, 0.3, 28)
"""Candidate distance scales of the calibration (bounded below: well separated examples would otherwise
drive the scale, and the confidence, to its extreme)."""
MIN_CALIBRATION = 4
"""Examples with a sibling needed before the weights and the scale are learned."""
MAX_WEIGHT_EXAMPLES = 400
"""At most this many examples (a seeded sample) are compared pairwise to learn the feature weights."""
TAU = 0.1
"""Distance scale of the similarity exp(-d / TAU) before calibration."""
NOVELTY = 0.3
"""Distance at which a taught category and "none of them" are equally likely, before calibration."""
MAX_FIT_POINTS = 2000
PLANE_TOLERANCE_M = 0.003
"""Inlier distance of the plane-fraction RANSAC, metres (a few times the camera's depth noise)."""
PLANE_HYPOTHESES = 48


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
    plane_fraction: float
    """Fraction of the points within PLANE_TOLERANCE_M of the best plane of a small RANSAC, in [0, 1]."""

    def to_json(self) -> dict[str, Any]:
        return {
            "hist": list(self.hist),
            "extents": list(self.extents),
            "planarity": self.planarity,
            "bend": list(self.bend),
            "plane_fraction": self.plane_fraction,
        }

    @staticmethod
    def from_json(d: dict[str, Any]) -> Descriptor:
        hist = tuple(float(v) for v in d["hist"])
        extents = tuple(float(v) for v in d["extents"])
        bend = tuple(float(v) for v in d["bend"])
        if len(hist) != HIST_BINS or len(extents) != 2 or len(bend) != 2:
            raise ValueError("descriptor has the wrong number of values")
        return Descriptor(
            hist,
            (extents[0], extents[1]),
            float(d["planarity"]),
            (bend[0], bend[1]),
            float(d["plane_fraction"]),
        )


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
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        return None
    box = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))  # work on the mask's bounding box
    crop_points = points[box]
    sel = mask[box] & (frame.depth[box] > 0) & np.all(np.isfinite(crop_points), axis=-1)
    pts = crop_points[sel].astype(np.float64)
    if pts.shape[0] < MIN_POINTS:
        return None
    hist = colour_histogram(frame.color[box], sel)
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
        plane_fraction(pts),
    )


def plane_fraction(pts: npt.NDArray[np.float64]) -> float:
    """Fraction of the points (N, 3) within PLANE_TOLERANCE_M of the best of PLANE_HYPOTHESES planes
    through random point triples (seeded, so a descriptor is reproducible): near 1 for a box seen from
    above, lower when side faces or a curved surface show."""
    rng = np.random.default_rng(0)
    tri = pts[rng.integers(0, pts.shape[0], (PLANE_HYPOTHESES, 3))]  # (P, 3, 3)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-9
    if not ok.any():
        return 0.0
    n = n[ok] / norm[ok, None]
    dist = np.abs((pts[None, :, :] - tri[ok, 0][:, None, :]) @ n[:, :, None])[..., 0]  # (P, N)
    return float((dist < PLANE_TOLERANCE_M).mean(axis=1).max())


def _pack(descs: list[Descriptor]) -> tuple[npt.NDArray[np.float64], ...]:
    """Descriptors as arrays: histograms (E, HIST_BINS), extents (E, 2), shape numbers (E, 4)."""
    return (
        np.array([d.hist for d in descs], np.float64).reshape(len(descs), HIST_BINS),
        np.array([d.extents for d in descs], np.float64).reshape(len(descs), 2),
        np.array([(d.planarity, *d.bend, d.plane_fraction) for d in descs], np.float64).reshape(
            len(descs), 4
        ),
    )


def feature_distances(
    a: tuple[npt.NDArray[np.float64], ...], b: tuple[npt.NDArray[np.float64], ...]
) -> npt.NDArray[np.float64]:
    """Per-feature distances between packed descriptors: (3, A, B) for colour, size, shape, each in
    [0, 1] (0: identical)."""
    ha, ea, sa = a
    hb, eb, sb = b
    bc = np.sqrt(ha)[:, None, :] * np.sqrt(hb)[None, :, :]
    d_colour = np.sqrt(np.maximum(0.0, 1.0 - bc.sum(axis=-1)))
    d_size = np.minimum(1.0, np.abs(np.log(ea[:, None, :] / eb[None, :, :])).mean(axis=-1) / math.log(2.0))
    d_shape = np.minimum(1.0, np.abs(sa[:, None, :] - sb[None, :, :]).mean(axis=-1))
    return np.stack([d_colour, d_size, d_shape])


@dataclass(frozen=True)
class Calibration:
    """The metric and the confidence scale, learned from the taught examples (see `calibrate`)."""

    weights: npt.NDArray[np.float64]
    """Weights of the (colour, size, shape) distances, (3,), summing to 1."""
    tau: float = TAU
    """Distance scale of the similarity exp(-d / tau)."""
    novelty: float = NOVELTY
    """Distance at which a taught category and "none of them" are equally likely, before calibration."""


def open_set_probabilities(
    d_cat: npt.NDArray[np.float64], tau: float, novelty: float
) -> npt.NDArray[np.float64]:
    """p_k = exp(-d_k / tau) / (exp(-novelty / tau) + sum_j exp(-d_j / tau)) for distances (N, K) to
    the nearest example of each taught category (inf: none); (N, K), each row summing to less than 1."""
    logits = np.concatenate([np.full((d_cat.shape[0], 1), -novelty / tau), -d_cat / tau], axis=1)
    logits -= logits.max(axis=1, keepdims=True)
    e = np.exp(logits)
    return e[:, 1:] / e.sum(axis=1, keepdims=True)


def calibrate(packed: tuple[npt.NDArray[np.float64], ...], categories: npt.NDArray[np.int64]) -> Calibration:
    """Learn the feature weights and the confidence scale from the taught examples.

    Weights: a feature counts as much as it separates the taught categories, its prior (PRIOR_WEIGHTS)
    times max(0, 1 - within / between), `within` and `between` being its mean distance over pairs of
    examples of the same and of different categories (colour that varies as much inside a category as
    between categories gets weight 0).

    Scale, by leave-one-out over the examples that have a sibling (another example of their category):
    `novelty` is NOVELTY_MARGIN x the 95th percentile of their distances to the nearest sibling, within
    [NOVELTY_MIN, NOVELTY_MAX] (an object clearly farther than taught members are from their own kind is
    "unknown");
    `tau` maximises the leave-one-out likelihood of the true category among TAU_GRID.

    Fewer than MIN_CALIBRATION examples with a sibling, or no two categories: the priors, TAU, NOVELTY.
    """
    prior = np.array([PRIOR_WEIGHTS[k] for k in FEATURES])
    n = categories.size
    if n > MAX_WEIGHT_EXAMPLES:
        keep = np.random.default_rng(0).choice(n, MAX_WEIGHT_EXAMPLES, replace=False)
        packed = tuple(x[keep] for x in packed)
        categories = categories[keep]
        n = MAX_WEIGHT_EXAMPLES
    same = categories[:, None] == categories[None, :]
    off = ~np.eye(n, dtype=bool)
    if (same & off).any(axis=1).sum() < MIN_CALIBRATION or not (~same).any():
        return Calibration(prior)
    f = feature_distances(packed, packed)
    within = f[:, same & off].mean(axis=1)
    between = f[:, ~same].mean(axis=1)
    separation = np.clip(1.0 - within / np.maximum(between, 1e-9), 0.0, 1.0)
    w = prior * separation
    weights = w / w.sum() if w.sum() > 1e-9 else prior

    d = np.tensordot(weights, f, axes=1)
    np.fill_diagonal(d, np.inf)  # leave one out
    present = np.unique(categories)
    d_cat = np.stack([d[:, categories == k].min(axis=1) for k in present], axis=1)  # (n, K')
    own = np.searchsorted(present, categories)
    has_sibling = np.isfinite(d_cat[np.arange(n), own])
    d_cat, own = d_cat[has_sibling], own[has_sibling]
    d_own = d_cat[np.arange(own.size), own]
    novelty = float(np.clip(NOVELTY_MARGIN * np.quantile(d_own, 0.95), NOVELTY_MIN, NOVELTY_MAX))
    best_tau, best_ll = TAU, -np.inf
    for tau in TAU_GRID:
        p = open_set_probabilities(d_cat, float(tau), novelty)[np.arange(own.size), own]
        ll = float(np.log(np.maximum(p, 1e-12)).mean())
        if ll > best_ll:
            best_tau, best_ll = float(tau), ll
    return Calibration(weights, best_tau, novelty)


@dataclass(frozen=True)
class _Model:
    """What classification needs, derived from the store: rebuilt after every change."""

    vocabulary: list[str]
    cat_index: npt.NDArray[np.int64]
    """Vocabulary index of each usable example, (E,)."""
    packed: tuple[npt.NDArray[np.float64], ...]
    """The usable examples' descriptors, packed by `_pack`."""
    calibration: Calibration


class ExemplarClassifier:
    """Nearest taught example per category, with an open-set confidence (see the module docstring)."""

    def __init__(self, cfg: ClassificationConfig, categories: list[Category], store_path: Path) -> None:
        self.min_confidence = cfg.min_confidence
        self.top_k = cfg.top_k
        self.store_path = store_path
        self._lock = threading.Lock()
        self._vocabulary = [c.name for c in categories]
        self._examples = self._load()
        self._model: _Model | None = None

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
            self._model = None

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
            self._model = None

    def rename(self, old: str, new: str) -> None:
        """Rename one category, keeping its examples. Controller thread only."""
        with self._lock:
            if old not in self._vocabulary:
                raise UserError(f"unknown category {old!r}")
            if new in self._vocabulary:
                raise UserError(f"category {new!r} already exists")
            names = [new if n == old else n for n in self._vocabulary]
        self.set_vocabulary([Category(n) for n in names], renames={old: new})

    def _snapshot(self) -> _Model:
        """The vocabulary, the usable examples packed, and the learned feature weights; cached until the
        examples or the vocabulary change. Any thread."""
        with self._lock:
            if self._model is None:
                vocabulary = list(self._vocabulary)
                examples = [e for e in self._examples if e.category in vocabulary]
                cat_index = np.array([vocabulary.index(e.category) for e in examples], np.int64)
                packed = _pack([e.descriptor for e in examples])
                self._model = _Model(vocabulary, cat_index, packed, calibrate(packed, cat_index))
            return self._model

    @property
    def calibration(self) -> Calibration:
        """The feature weights and confidence scale in use, learned from the taught examples. Any thread."""
        return self._snapshot().calibration

    @property
    def weights(self) -> dict[str, float]:
        """The feature weights in use (colour, size, shape). Any thread."""
        return dict(zip(FEATURES, self.calibration.weights.tolist(), strict=True))

    def probabilities(
        self, frame: Frame, masks: list[npt.NDArray[np.bool_]], points: npt.NDArray[np.float32]
    ) -> tuple[list[str], npt.NDArray[np.float64]]:
        """The vocabulary and open-set probabilities over it, (N objects, K categories).

        A row sums to at most 1; the rest is the probability that the object is none of the taught
        categories. Categories without examples, and objects without a descriptor, get 0. Any thread.
        """
        model = self._snapshot()
        out = np.zeros((len(masks), len(model.vocabulary)))
        if model.cat_index.size == 0:
            return model.vocabulary, out
        descs = [describe(frame, m, points) for m in masks]
        rows = [i for i, d in enumerate(descs) if d is not None]
        if not rows:
            return model.vocabulary, out
        objs = _pack([descs[i] for i in rows])
        cal = model.calibration
        d = np.tensordot(cal.weights, feature_distances(objs, model.packed), axes=1)  # (N, E)
        taught = np.unique(model.cat_index)
        d_cat = np.stack([d[:, model.cat_index == k].min(axis=1) for k in taught], axis=1)
        out[np.ix_(rows, taught)] = open_set_probabilities(d_cat, cal.tau, cal.novelty)
        return model.vocabulary, out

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
