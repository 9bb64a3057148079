"""Categories taught by example: the weight-free `exemplar` classifier.

An operator assigns a category to an object (`teach`); later objects are labelled by their nearest taught
example in a descriptor space that needs no network. The descriptor (`describe`) is computed from the
object's 3-D points (the organised cloud under its mask) and, for colour, its pixels:

- colour: a histogram of the masked pixels in HSV. Chromatic pixels (saturation >= 0.2 and value >= 0.15)
  fall into 16 hue x 2 saturation bins, the rest into 4 achromatic value bins; the hue bins are smoothed
  circularly by (1/4, 1/2, 1/4) so a small hue shift moves mass to a neighbour bin. Distance: Hellinger.
- size (metres, as logarithms): the two largest extents of the points along their principal axes (5th to
  95th percentile), the radius of the best sphere, the radius and the axial length of the best cylinder.
- shape (dimensionless, pose-free): the extents' ratios (second / first, third / first: the height
  profile's depth against the object's length); planarity 1 - lambda_3 / lambda_2 of the points'
  covariance; the principal curvatures k of a quadric z = a u^2 + b uv + c v^2 + d u + e v + f fitted in
  the principal frame as |k| r (r a quarter of the summed extents: 0 for a plane, about 1 for a ball's
  cap), their ratio, and the share of points within PLANE_TOLERANCE_M of the quadric; the fitted plane's
  share of the points (a seeded RANSAC) and the share of the best two planes (a box showing two faces); the
  outline of that plane's points in the plane, as convex-hull area over its minimum rectangle (1 for a
  box's face, pi / 4 for a can's lid) and that rectangle's aspect ratio; the solidity of the points'
  footprint in the principal plane; the spread of the surface normals (the two smaller eigenvalues of
  their scatter: 0, 0 for a plane; one for a cylinder or two faces; two for a sphere); and the share of the
  points on the best sphere and on the best cylinder (its axis is the normals' least-spread direction;
  both fits re-weighted to their inliers, so a bottle's neck does not bend its body's radius).

Every random choice is seeded: the same mask and points always give the same descriptor.

Distances: per feature |a - b| / scale, clipped to CAP (colour: the Hellinger distance / scale). The
distance between two objects is the weighted sum over features, weights summing to 1. `calibrate` learns
the metric and the confidence from the taught examples:

- scales: each feature's median difference over pairs of taught examples (so a feature's typical spread
  between objects is 1, whatever its unit);
- weights: Neighbourhood Components Analysis (Goldberger et al. 2004), restricted to one weight per
  feature: maximise the leave-one-out log-likelihood that an example's soft nearest neighbour
  (softmax of -distance) is of its own category, by gradient ascent from the priors (colour 0.5, size
  0.3, shape 0.2, split evenly inside each group); colour that does not follow the category drops out;
- confidence, open-set: category k scores s_k = exp(-d_k / tau), d_k the distance to its nearest
  example, and an implicit "none of them" option scores exp(-novelty / tau); p_k = s_k /
  (exp(-novelty / tau) + sum_j s_j). `novelty` comes from the taught examples' distances to their nearest
  sibling and `tau` maximises the leave-one-out likelihood.

Until at least MIN_CALIBRATION examples have a sibling, the priors, DEFAULT_SCALES, tau = 0.1 and novelty
= 0.3 hold: an exact match to one taught category then gets 1 / (1 + e^-3) = 0.95, an object 0.3 away
from everything 0.5 or less, and two equally near categories split their mass. `1 - sum_k p_k` is the
probability that the object is none of the taught categories; the combined `clip+exemplar` backend hands
that mass to CLIP.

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
from collections import deque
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

STORE_VERSION = 2
"""Version 2: the shape descriptor of `describe` (version 1 stores, with fewer numbers, must be taught
again)."""
HUE_BINS = 16
SAT_BINS = 2
GREY_BINS = 4
HIST_BINS = HUE_BINS * SAT_BINS + GREY_BINS
MIN_POINTS = 20
"""Fewer valid points than this in a mask: no descriptor (classified "unknown", cannot be taught)."""
SIZE_FEATURES = ("log_length", "log_width", "log_sphere_radius", "log_cylinder_radius", "log_cylinder_length")
SHAPE_FEATURES = (
    "width_ratio",
    "depth_ratio",
    "planarity",
    "bend_major",
    "bend_minor",
    "bend_ratio",
    "quadric_share",
    "plane_share",
    "two_plane_share",
    "face_rectangularity",
    "face_aspect",
    "solidity",
    "normal_spread_2",
    "normal_spread_3",
    "sphere_share",
    "cylinder_share",
)
FEATURES = ("colour", *SIZE_FEATURES, *SHAPE_FEATURES)
"""Every distance the metric weighs, in order: colour, then the size and shape numbers of `Descriptor`."""
_NUMBERS = (*SIZE_FEATURES, *SHAPE_FEATURES)
_GATED = [
    ([_NUMBERS.index(f) for f in dims], _NUMBERS.index(share))
    for dims, share in (
        (("log_sphere_radius",), "sphere_share"),
        (("log_cylinder_radius", "log_cylinder_length"), "cylinder_share"),
        (("face_rectangularity", "face_aspect"), "plane_share"),
    )
]
"""(dimensions, the share gating them) as column indices of the packed numbers (see `raw_differences`)."""
GROUPS = {"colour": ("colour",), "size": SIZE_FEATURES, "shape": SHAPE_FEATURES}
PRIOR_WEIGHTS = {"colour": 0.5, "size": 0.3, "shape": 0.2}
"""Group weights before anything is learned, split evenly over each group's features (see `calibrate`)."""
DEFAULT_SCALES = {
    "colour": 0.3,
    **dict.fromkeys(SIZE_FEATURES, 0.5),
    **dict.fromkeys(SHAPE_FEATURES, 0.5),
    "bend_major": 1.0,
    "bend_minor": 1.0,
}
"""Feature scales before anything is learned: colour's Hellinger distance, log sizes (0.5: a factor of
1.65), shares and ratios (half their range), bends (half of [0, 2])."""
SCALE_FLOOR = 0.05
"""A learned scale is at least this share of the feature's default scale (near-identical examples must not
make every small difference huge)."""
CAP = 3.0
"""A feature's distance is clipped at CAP scales, so one wild number cannot decide alone."""
NCA_STEPS, NCA_RATE = 300, 0.1
"""Gradient-ascent steps and step size (on the log weights) of the metric learning."""
NCA_DECAY = 0.03
"""L1 penalty on the weights in the metric learning: a feature that does not help (a constant one, or
colour where colours are random) fades instead of keeping its prior."""
NOVELTY_MARGIN = 1.5
NOVELTY_MIN, NOVELTY_MAX = 0.15, 1.5
"""The calibrated novelty distance: NOVELTY_MARGIN x the 95th percentile of the taught examples' distances
to their nearest sibling, within this range (a handful of examples understates a category's spread)."""
TAU_GRID = np.geomspace(0.02, 1.0, 40)
"""Candidate distance scales of the calibration (bounded below: well separated examples would otherwise
drive the scale, and the confidence, to its extreme)."""
MIN_CALIBRATION = 4
"""Examples with a sibling needed before the metric and the scale are learned."""
MAX_WEIGHT_EXAMPLES = 400
"""At most this many examples (a seeded sample) are compared pairwise to learn the metric."""
TAU = 0.1
"""Distance scale of the similarity exp(-d / TAU) before calibration."""
NOVELTY = 0.3
"""Distance at which a taught category and "none of them" are equally likely, before calibration."""
MAX_FIT_POINTS = 2000
PLANE_TOLERANCE_M = 0.003
"""Inlier distance of the plane, sphere, cylinder and quadric fits, metres (a few times the camera's depth
noise at 0.5 m)."""
PLANE_HYPOTHESES = 64
ROBUST_FIT_ROUNDS = 3
"""The sphere and cylinder fits are refitted this many times to the points within 3 (last: 1) tolerances."""
NORMAL_BLOCKS = 16
"""Surface normals come from the points averaged over blocks of about 1/16 of the mask's side."""
SAME_PLACE_M = 0.01
SAME_OBJECT_DISTANCE = 0.5
"""An object whose points' centroid lies within SAME_PLACE_M of one labelled lately and whose descriptor
is within SAME_OBJECT_DISTANCE of it (the camera's noise moves an unmoved object's descriptor by 0.1 at the
median, 0.4 at most, in the sim) is that object, unmoved: it keeps that label (see `_Recent`)."""
RECENT_OBJECTS = 512
"""How many lately labelled objects are remembered."""


@dataclass(frozen=True)
class Descriptor:
    """The weight-free description of one object (see the module docstring)."""

    hist: tuple[float, ...]
    """Normalised HSV histogram, HIST_BINS values summing to 1."""
    size: tuple[float, ...]
    """The SIZE_FEATURES, natural logarithms of metres."""
    shape: tuple[float, ...]
    """The SHAPE_FEATURES, dimensionless."""

    def to_json(self) -> dict[str, Any]:
        return {
            "hist": list(self.hist),
            "size": dict(zip(SIZE_FEATURES, self.size, strict=True)),
            "shape": dict(zip(SHAPE_FEATURES, self.shape, strict=True)),
        }

    @staticmethod
    def from_json(d: dict[str, Any]) -> Descriptor:
        hist = tuple(float(v) for v in d["hist"])
        if len(hist) != HIST_BINS:
            raise ValueError("descriptor has the wrong number of histogram bins")
        return Descriptor(
            hist,
            tuple(float(d["size"][k]) for k in SIZE_FEATURES),
            tuple(float(d["shape"][k]) for k in SHAPE_FEATURES),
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

    Returns None when the mask has fewer than MIN_POINTS pixels with a depth reading. Deterministic.
    """
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        return None
    box = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))  # work on the mask's bounding box
    crop_points = points[box].astype(np.float64)
    sel = mask[box] & (frame.depth[box] > 0) & np.all(np.isfinite(crop_points), axis=-1)
    if np.count_nonzero(sel) < MIN_POINTS:
        return None
    hist = colour_histogram(frame.color[box], sel)
    size, shape = shape_numbers(crop_points, sel)
    return Descriptor(tuple(float(x) for x in hist), size, shape)


def mask_centroid(
    frame: Frame, mask: npt.NDArray[np.bool_], points: npt.NDArray[np.float32]
) -> npt.NDArray[np.float64]:
    """The mean of the mask's valid points, (3,), metres (where an object is, for `_Recent`)."""
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    box = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
    pts = points[box]
    sel = mask[box] & (frame.depth[box] > 0) & np.all(np.isfinite(pts), axis=-1)
    return pts[sel].astype(np.float64).mean(axis=0)


def shape_numbers(
    grid: npt.NDArray[np.float64], sel: npt.NDArray[np.bool_]
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The SIZE_FEATURES and SHAPE_FEATURES of the points `grid[sel]` ((h, w, 3) organised, (h, w) bool)."""
    rng = np.random.default_rng(0)
    pts = grid[sel]
    if pts.shape[0] > MAX_FIT_POINTS:
        pts = pts[np.sort(rng.choice(pts.shape[0], MAX_FIT_POINTS, replace=False))]
    centred = pts - pts.mean(axis=0)
    evals, evecs = np.linalg.eigh(centred.T @ centred / pts.shape[0])
    evals, evecs = evals[::-1], evecs[:, ::-1]  # descending: two in-surface axes, then the normal
    local = centred @ evecs
    lo, hi = np.percentile(local, [5, 95], axis=0)
    ext = np.maximum(hi - lo, 1e-4)
    planarity = float(np.clip(1.0 - evals[2] / max(evals[1], 1e-12), 0.0, 1.0))

    u, v, w = local[:, 0], local[:, 1], local[:, 2]
    design = np.stack([u * u, u * v, v * v, u, v, np.ones_like(u)], axis=1)
    coef = _least_squares(design, w)
    hessian = np.array([[2 * coef[0], coef[1]], [coef[1], 2 * coef[2]]])
    k = np.sort(np.abs(np.linalg.eigvalsh(hessian)))[::-1]
    bend = np.clip(k * float(ext[:2].sum()) / 4.0, 0.0, 2.0)
    quadric_share = float((np.abs(w - design @ coef) < PLANE_TOLERANCE_M).mean())

    first = _best_plane(pts, rng)
    plane_share = float(first.mean())
    rest = pts[~first]
    two = plane_share
    if rest.shape[0] >= MIN_POINTS:
        two += float(_best_plane(rest, rng).sum()) / pts.shape[0]
    rect, aspect = _face_outline(pts[first])

    centre, radius, on_sphere = _robust_sphere(pts)
    sphere_share = float(on_sphere.mean()) if radius < 1.5 * ext[0] else 0.0
    spread, axis = _normal_spread(grid, sel)
    cyl_radius, cyl_length, cyl_share = _robust_cylinder(pts, axis, float(ext[0]))
    size = (
        math.log(ext[0]),
        math.log(ext[1]),
        math.log(min(radius, 1.0)),
        math.log(min(cyl_radius, 1.0)),
        math.log(max(cyl_length, 1e-3)),
    )
    shape = (
        float(ext[1] / ext[0]),
        float(min(ext[2] / ext[0], 1.0)),
        planarity,
        float(bend[0]),
        float(bend[1]),
        float(k[1] / max(k[0], 1e-9)),
        quadric_share,
        plane_share,
        min(two, 1.0),
        rect,
        aspect,
        _solidity(local[:, :2], float(ext[0])),
        float(spread[1]),
        float(spread[0]),
        sphere_share,
        cyl_share,
    )
    return size, shape


def _best_plane(pts: npt.NDArray[np.float64], rng: np.random.Generator) -> npt.NDArray[np.bool_]:
    """Inliers (within PLANE_TOLERANCE_M) of the best of PLANE_HYPOTHESES planes through random triples."""
    tri = pts[rng.integers(0, pts.shape[0], (PLANE_HYPOTHESES, 3))]  # (P, 3, 3)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-9
    if not ok.any():
        return np.zeros(pts.shape[0], bool)
    n = n[ok] / norm[ok, None]
    inliers = np.abs((pts[None, :, :] - tri[ok, 0][:, None, :]) @ n[:, :, None])[..., 0] < PLANE_TOLERANCE_M
    return inliers[int(inliers.sum(axis=1).argmax())]


def _face_outline(face: npt.NDArray[np.float64]) -> tuple[float, float]:
    """(convex-hull area / minimum-area rectangle, the rectangle's short / long side) of a planar point
    set, in its own plane; (0, 0) for fewer than MIN_POINTS points."""
    if face.shape[0] < MIN_POINTS:
        return 0.0, 0.0
    c = face - face.mean(axis=0)
    _, _, vt = np.linalg.svd(c, full_matrices=False)
    flat = (c @ vt[:2].T).astype(np.float32)
    hull = cv2.convexHull(flat)
    (_, _), (a, b), _ = cv2.minAreaRect(flat)
    if a * b <= 0:
        return 0.0, 0.0
    return float(min(1.0, cv2.contourArea(hull) / (a * b))), float(min(a, b) / max(a, b))


def _solidity(uv: npt.NDArray[np.float64], length: float) -> float:
    """Footprint area / its convex hull's, on a grid of length / 24 cells (closed by one cell)."""
    cell = length / 24.0
    ij = np.floor((uv - uv.min(axis=0)) / cell).astype(np.int32)
    occ = np.zeros(tuple(ij.max(axis=0) + 1), np.uint8)
    occ[ij[:, 0], ij[:, 1]] = 1
    occ = cv2.morphologyEx(np.pad(occ, 1), cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
    contours, _ = cv2.findContours(occ, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    hull = cv2.convexHull(np.concatenate(contours))
    # the hull runs through cell corners, the cells fill their squares: half the perimeter's cells differ
    area = cv2.contourArea(hull) + 0.5 * cv2.arcLength(hull, True) + 1.0
    return float(min(1.0, occ.sum() / area))


def _least_squares(a: npt.NDArray[np.float64], b: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """argmin |a x - b| for a tall (N, k) `a` through the normal equations (k <= 6: far cheaper than an
    SVD), with a relative ridge of 1e-12 so that a degenerate point set still gives an answer."""
    ata = a.T @ a
    ridge = 1e-12 * max(float(np.trace(ata)), 1e-30) / ata.shape[0]
    return np.linalg.solve(ata + ridge * np.eye(ata.shape[0]), a.T @ b)


def _sphere_fit(p: npt.NDArray[np.float64]) -> tuple[npt.NDArray[np.float64], float]:
    design = np.concatenate([2.0 * p, np.ones((p.shape[0], 1))], axis=1)
    sol = _least_squares(design, (p * p).sum(axis=1))
    centre = sol[:3]
    return centre, math.sqrt(max(float(sol[3] + centre @ centre), 1e-12))


def _circle_fit(q: npt.NDArray[np.float64]) -> tuple[npt.NDArray[np.float64], float]:
    design = np.concatenate([2.0 * q, np.ones((q.shape[0], 1))], axis=1)
    sol = _least_squares(design, (q * q).sum(axis=1))
    centre = sol[:2]
    return centre, math.sqrt(max(float(sol[2] + centre @ centre), 1e-12))


def _robust_sphere(
    p: npt.NDArray[np.float64],
) -> tuple[npt.NDArray[np.float64], float, npt.NDArray[np.bool_]]:
    """The best sphere (algebraic fit, refitted to its inliers) and its inliers."""
    centre, radius = _sphere_fit(p)
    for k in range(ROBUST_FIT_ROUNDS):
        res = np.abs(np.linalg.norm(p - centre, axis=1) - radius)
        keep = res < PLANE_TOLERANCE_M * (3 if k < ROBUST_FIT_ROUNDS - 1 else 1)
        if keep.sum() < MIN_POINTS:
            break
        centre, radius = _sphere_fit(p[keep])
    return centre, radius, np.abs(np.linalg.norm(p - centre, axis=1) - radius) < PLANE_TOLERANCE_M


def _normal_spread(
    grid: npt.NDArray[np.float64], sel: npt.NDArray[np.bool_]
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """The eigenvalues (ascending, summing to 1) of the scatter of the surface normals, and the direction
    of least spread (a cylinder's axis). Normals: cross products of neighbouring block means (blocks of
    about 1/NORMAL_BLOCKS of the mask's side, at least 3/4 inside it); zeros without enough of them."""
    b = max(2, round(math.sqrt(float(sel.sum())) / NORMAL_BLOCKS))
    gh, gw = sel.shape[0] // b, sel.shape[1] // b
    none = (np.zeros(3), np.array([0.0, 0.0, 1.0]))
    if gh < 3 or gw < 3:
        return none
    s = sel[: gh * b, : gw * b]
    total = np.where(s[..., None], grid[: gh * b, : gw * b], 0.0).reshape(gh, b, gw, b, 3).sum(axis=(1, 3))
    count = s.reshape(gh, b, gw, b).sum(axis=(1, 3))
    ok = count >= 0.75 * b * b
    mean = total / np.maximum(count, 1)[..., None]
    dx = mean[1:-1, 2:] - mean[1:-1, :-2]
    dy = mean[2:, 1:-1] - mean[:-2, 1:-1]
    both = ok[1:-1, 2:] & ok[1:-1, :-2] & ok[2:, 1:-1] & ok[:-2, 1:-1] & ok[1:-1, 1:-1]
    n = np.cross(dx, dy)[both]
    norm = np.linalg.norm(n, axis=1)
    n = n[norm > 1e-12] / norm[norm > 1e-12, None]
    if n.shape[0] < 6:
        return none
    evals, evecs = np.linalg.eigh(n.T @ n / n.shape[0])
    return np.clip(evals, 0.0, 1.0), evecs[:, 0]


def _robust_cylinder(
    p: npt.NDArray[np.float64], axis: npt.NDArray[np.float64], length: float
) -> tuple[float, float, float]:
    """(radius, axial length of the inliers, inlier share) of the best cylinder along `axis`: a circle fit
    of the points projected across the axis, refitted to its inliers. A radius above `length` (the object's
    extent) is a plane, not a cylinder: share 0."""
    a = np.cross(axis, [1.0, 0.0, 0.0])
    if np.linalg.norm(a) < 1e-3:
        a = np.cross(axis, [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    q = np.stack([p @ a, p @ np.cross(axis, a)], axis=1)
    centre, radius = _circle_fit(q)
    for k in range(ROBUST_FIT_ROUNDS):
        res = np.abs(np.linalg.norm(q - centre, axis=1) - radius)
        keep = res < PLANE_TOLERANCE_M * (3 if k < ROBUST_FIT_ROUNDS - 1 else 1)
        if keep.sum() < MIN_POINTS:
            break
        centre, radius = _circle_fit(q[keep])
    inliers = np.abs(np.linalg.norm(q - centre, axis=1) - radius) < PLANE_TOLERANCE_M
    if radius >= length or inliers.sum() < MIN_POINTS:
        return min(radius, 1.0), 1e-3, 0.0
    t = p[inliers] @ axis
    return radius, float(np.percentile(t, 97) - np.percentile(t, 3)), float(inliers.mean())


def _pack(descs: list[Descriptor]) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Descriptors as arrays: histograms (E, HIST_BINS) and the size and shape numbers (E, F - 1)."""
    return (
        np.array([d.hist for d in descs], np.float64).reshape(len(descs), HIST_BINS),
        np.array([(*d.size, *d.shape) for d in descs], np.float64).reshape(len(descs), len(FEATURES) - 1),
    )


def raw_differences(
    a: tuple[npt.NDArray[np.float64], ...], b: tuple[npt.NDArray[np.float64], ...]
) -> npt.NDArray[np.float64]:
    """Per-feature differences between packed descriptors, (A, B, F) in the order of FEATURES: colour's
    Hellinger distance, then |a - b| of each size and shape number. A fitted primitive's dimensions (the
    sphere's radius; the cylinder's radius and length; the plane's outline) count only as much as that
    primitive explains both objects: their differences are scaled by the smaller of the two shares."""
    ha, xa = a
    hb, xb = b
    d_colour = np.sqrt(np.maximum(0.0, 1.0 - np.sqrt(ha) @ np.sqrt(hb).T))[..., None]
    d = np.abs(xa[:, None, :] - xb[None, :, :])
    for dims, share in _GATED:
        d[..., dims] *= np.minimum(xa[:, None, share], xb[None, :, share])[..., None]
    return np.concatenate([d_colour, d], axis=2)


def feature_distances(
    a: tuple[npt.NDArray[np.float64], ...],
    b: tuple[npt.NDArray[np.float64], ...],
    scales: npt.NDArray[np.float64],
) -> npt.NDArray[np.float64]:
    """`raw_differences` over their scales, clipped to CAP: (A, B, F), 0 for identical descriptors."""
    return np.minimum(raw_differences(a, b) / scales, CAP)


def prior_weights() -> npt.NDArray[np.float64]:
    """The FEATURES' weights before learning: PRIOR_WEIGHTS split evenly inside each group."""
    w = {f: PRIOR_WEIGHTS[g] / len(fs) for g, fs in GROUPS.items() for f in fs}
    return np.array([w[f] for f in FEATURES])


@dataclass(frozen=True)
class Calibration:
    """The metric and the confidence scale, learned from the taught examples (see `calibrate`)."""

    weights: npt.NDArray[np.float64]
    """Weights of the FEATURES' distances, (F,), summing to 1."""
    scales: npt.NDArray[np.float64]
    """Scales of the FEATURES' raw differences, (F,)."""
    tau: float = TAU
    """Distance scale of the similarity exp(-d / tau)."""
    novelty: float = NOVELTY
    """Distance at which a taught category and "none of them" are equally likely, before calibration."""


def default_calibration() -> Calibration:
    return Calibration(prior_weights(), np.array([DEFAULT_SCALES[f] for f in FEATURES]))


def open_set_probabilities(
    d_cat: npt.NDArray[np.float64], tau: float, novelty: float
) -> npt.NDArray[np.float64]:
    """p_k = exp(-d_k / tau) / (exp(-novelty / tau) + sum_j exp(-d_j / tau)) for distances (N, K) to
    the nearest example of each taught category (inf: none); (N, K), each row summing to less than 1."""
    logits = np.concatenate([np.full((d_cat.shape[0], 1), -novelty / tau), -d_cat / tau], axis=1)
    logits -= logits.max(axis=1, keepdims=True)
    e = np.exp(logits)
    return e[:, 1:] / e.sum(axis=1, keepdims=True)


def learn_weights(
    f: npt.NDArray[np.float64], same: npt.NDArray[np.bool_], start: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    """Per-feature weights by Neighbourhood Components Analysis: gradient ascent on the log weights of
    the mean over examples with a sibling of log sum_{j same} p_ij, p_ij = softmax_j(-sum_f w_f f_ijf)
    (j != i). `f` is (n, n, F), `same` (n, n) without the diagonal; `start` sets the softmax's initial
    sharpness too (its sum). Returns the learned weights normalised to sum to 1."""
    has = same.any(axis=1)
    log_w = np.log(start)
    eye = np.eye(same.shape[0], dtype=bool)
    for _ in range(NCA_STEPS):
        w = np.exp(log_w)
        d = f @ w
        d[eye] = np.inf
        p = np.exp(-(d - d.min(axis=1, keepdims=True)))
        p /= p.sum(axis=1, keepdims=True)
        p_same = np.where(same, p, 0.0)
        p_own = np.maximum(p_same.sum(axis=1), 1e-12)
        # d log p_own / d w_f = sum_j p_ij f_ijf - sum_{j same} p_ij f_ijf / p_own
        grad = np.einsum("ij,ijf->if", p, f) - np.einsum("ij,ijf->if", p_same, f) / p_own[:, None]
        log_w += NCA_RATE * (grad[has].mean(axis=0) - NCA_DECAY) * w
    w = np.exp(log_w)
    return w / w.sum()


def calibrate(packed: tuple[npt.NDArray[np.float64], ...], categories: npt.NDArray[np.int64]) -> Calibration:
    """Learn the metric and the confidence scale from the taught examples.

    Scales: each feature's median raw difference over pairs of examples (a floor keeps a constant feature
    from dividing by zero). Weights: `learn_weights` from the priors.

    Confidence, by leave-one-out over the examples that have a sibling (another example of their
    category): `novelty` is NOVELTY_MARGIN x the 95th percentile of their distances to the nearest
    sibling, within [NOVELTY_MIN, NOVELTY_MAX] (an object clearly farther than taught members are from
    their own kind is "unknown"); `tau` maximises the leave-one-out likelihood of the true category among
    TAU_GRID.

    Fewer than MIN_CALIBRATION examples with a sibling, or no two categories: `default_calibration()`.
    """
    n = categories.size
    if n > MAX_WEIGHT_EXAMPLES:
        keep = np.random.default_rng(0).choice(n, MAX_WEIGHT_EXAMPLES, replace=False)
        packed = tuple(x[keep] for x in packed)
        categories = categories[keep]
        n = MAX_WEIGHT_EXAMPLES
    same = categories[:, None] == categories[None, :]
    off = ~np.eye(n, dtype=bool)
    if (same & off).any(axis=1).sum() < MIN_CALIBRATION or not (~same).any():
        return default_calibration()
    raw = raw_differences(packed, packed)
    pairs = raw[np.triu_indices(n, 1)]
    defaults = np.array([DEFAULT_SCALES[f] for f in FEATURES])
    scales = np.maximum(np.median(pairs, axis=0), SCALE_FLOOR * defaults)
    f = np.minimum(raw / scales, CAP)
    weights = learn_weights(f, same & off, prior_weights() * len(FEATURES))

    d = f @ weights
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
    return Calibration(weights, scales, best_tau, novelty)


class _Recent:
    """Objects labelled lately under one model: where each was, its descriptor and its probabilities.

    A label must stay put while its object does not move, yet the camera's noise moves every descriptor a
    little, and an object near a decision boundary would flip between frames. An object found here (same
    place, nearly the same descriptor) gets the remembered probabilities instead of fresh ones. Teaching
    or a vocabulary change builds a new model, and with it an empty memory. Any thread (one lock).
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._items: deque[
            tuple[npt.NDArray[np.float64], tuple[npt.NDArray[np.float64], ...], npt.NDArray[np.float64]]
        ] = deque(maxlen=RECENT_OBJECTS)
        self.recalled = 0
        """How many objects were given remembered probabilities."""

    def find(
        self, centroid: npt.NDArray[np.float64], packed: tuple[npt.NDArray[np.float64], ...], cal: Calibration
    ) -> npt.NDArray[np.float64] | None:
        """The remembered probabilities of this object (one packed descriptor at `centroid`), or None."""
        with self._lock:
            near = [it for it in self._items if np.linalg.norm(it[0] - centroid) < SAME_PLACE_M]
            if not near:
                return None
            d = [float(feature_distances(packed, it[1], cal.scales)[0, 0] @ cal.weights) for it in near]
            j = int(np.argmin(d))
            if d[j] >= SAME_OBJECT_DISTANCE:
                return None
            self.recalled += 1
            return near[j][2].copy()

    def add(
        self,
        centroid: npt.NDArray[np.float64],
        packed: tuple[npt.NDArray[np.float64], ...],
        row: npt.NDArray[np.float64],
    ) -> None:
        with self._lock:
            self._items.append((centroid, packed, row.copy()))


@dataclass(frozen=True)
class _Model:
    """What classification needs, derived from the store: rebuilt after every change."""

    vocabulary: list[str]
    cat_index: npt.NDArray[np.int64]
    """Vocabulary index of each usable example, (E,)."""
    packed: tuple[npt.NDArray[np.float64], ...]
    """The usable examples' descriptors, packed by `_pack`."""
    calibration: Calibration
    recent: _Recent
    """The objects this model labelled lately."""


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
            if isinstance(data, dict) and data.get("version") == 1:
                raise UserError(
                    f"{p}: an exemplar store of version 1 (an earlier descriptor): remove it and teach again"
                )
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
                self._model = _Model(vocabulary, cat_index, packed, calibrate(packed, cat_index), _Recent())
            return self._model

    @property
    def calibration(self) -> Calibration:
        """The feature weights and confidence scale in use, learned from the taught examples. Any thread."""
        return self._snapshot().calibration

    @property
    def weights(self) -> dict[str, float]:
        """The weights in use summed per group (colour, size, shape). Any thread."""
        w = dict(zip(FEATURES, self.calibration.weights.tolist(), strict=True))
        return {g: sum(w[f] for f in fs) for g, fs in GROUPS.items()}

    def probabilities(
        self, frame: Frame, masks: list[npt.NDArray[np.bool_]], points: npt.NDArray[np.float32]
    ) -> tuple[list[str], npt.NDArray[np.float64]]:
        """The vocabulary and open-set probabilities over it, (N objects, K categories).

        A row sums to at most 1; the rest is the probability that the object is none of the taught
        categories. Categories without examples, and objects without a descriptor, get 0. An object that
        has not moved since this model last labelled it keeps its probabilities (`_Recent`). Any thread.
        """
        model = self._snapshot()
        out = np.zeros((len(masks), len(model.vocabulary)))
        if model.cat_index.size == 0:
            return model.vocabulary, out
        cal = model.calibration
        taught = np.unique(model.cat_index)
        for i, m in enumerate(masks):
            desc = describe(frame, m, points)
            if desc is None:
                continue
            obj = _pack([desc])
            centroid = mask_centroid(frame, m, points)
            row = model.recent.find(centroid, obj, cal)
            if row is None:
                d = feature_distances(obj, model.packed, cal.scales)[0] @ cal.weights  # (E,)
                d_cat = np.array([[d[model.cat_index == k].min() for k in taught]])
                row = np.zeros(len(model.vocabulary))
                row[taught] = open_set_probabilities(d_cat, cal.tau, cal.novelty)[0]
                model.recent.add(centroid, obj, row)
            out[i] = row
        return model.vocabulary, out

    @property
    def recalled(self) -> int:
        """How many objects the current model labelled from memory, unmoved (`_Recent`). Any thread."""
        return self._snapshot().recent.recalled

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
