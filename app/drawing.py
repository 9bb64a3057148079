"""Pure drawing helpers of the dashboard: colour ramps, small meshes, the voxel-downsampled cloud, the camera
image with its masks, and the text that says what a click hit.

No state and no viser calls: `app.scene` draws with them, the Pick tab (`app.gui.pick`) shows `describe`'s
text, and any thread may call them.
"""

from __future__ import annotations

import html
import re
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from pipeline.ranking import RankedObject, Ranking
from pipeline.result import REASONS, PipelineResult

REASON_COLORS = {
    "too_steep": (140, 140, 140),
    "cup_off_surface": (230, 120, 40),
    "near_wall": (200, 40, 200),
    "outside_workspace": (120, 60, 20),
    "failed_before": (200, 30, 30),
}


def instance_colors(n: int) -> npt.NDArray[np.uint8]:
    """n distinct colours, (n, 3) uint8 (golden-ratio hues)."""
    h = (np.arange(n) * 0.618034) % 1.0
    hsv = np.stack([h * 179, np.full(n, 200), np.full(n, 230)], -1).astype(np.uint8)[None]
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0]


def score_colors(s: npt.NDArray[np.floating]) -> npt.NDArray[np.uint8]:
    """A purple (low) to blue to cyan (high) ramp for values in [0, 1], (N,) -> (N, 3) uint8. It keeps
    clear of the bin's yellow and of the reason colours (grey, orange, magenta, red)."""
    s = np.clip(np.nan_to_num(np.asarray(s, np.float64)), 0.0, 1.0)[:, None]
    lo = np.array([90, 20, 120.0])
    mid = np.array([30, 80, 230.0])
    hi = np.array([0, 230, 240.0])
    out = np.where(s < 0.5, lo + (mid - lo) * (s / 0.5), mid + (hi - mid) * ((s - 0.5) / 0.5))
    return out.astype(np.uint8)


@dataclass
class Cloud:
    """The downsampled cloud last sent: positions (N, 3) float32 world, pixels (N, 2) int (row, col)."""

    points: npt.NDArray[np.float32]
    pixels: npt.NDArray[np.int32]


def voxel_downsample(
    points: npt.NDArray[np.float32], valid: npt.NDArray[np.bool_], voxel: float, stride: int = 2
) -> Cloud:
    """One point per occupied voxel of an organised cloud (H, W, 3), keeping its pixel; stride subsamples
    the pixel grid first (cheaper than voxelising every pixel)."""
    rows, cols = np.nonzero(valid[::stride, ::stride])
    rows *= stride
    cols *= stride
    p = points[rows, cols]
    if not len(p):
        return Cloud(np.zeros((0, 3), np.float32), np.zeros((0, 2), np.int32))
    keys = np.floor(p * (1.0 / voxel)).astype(np.int64)
    keys -= keys.min(axis=0)
    span = keys.max(axis=0) + 1
    flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]
    # The first point of every occupied voxel (a quicksort and a neighbour comparison: cheaper than
    # np.unique(return_index=True), which sorts stably).
    order = np.argsort(flat, kind="quicksort")
    s = flat[order]
    keep = np.empty(len(s), bool)
    keep[0] = True
    np.not_equal(s[1:], s[:-1], out=keep[1:])
    first = order[keep]
    return Cloud(p[first].astype(np.float32), np.stack([rows[first], cols[first]], -1).astype(np.int32))


def octahedron(r: float) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.int32]]:
    v = np.array([[r, 0, 0], [-r, 0, 0], [0, r, 0], [0, -r, 0], [0, 0, r], [0, 0, -r]], np.float32)
    f = np.array(
        [[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]], np.int32
    )
    return v, f


def disc(
    center: npt.NDArray, normal: npt.NDArray, radius: float, n: int = 24
) -> tuple[np.ndarray, np.ndarray]:
    """A flat disc mesh (vertices (n+1, 3), faces (n, 3)) at `center` facing `normal`."""
    nz = normal / (np.linalg.norm(normal) + 1e-12)
    a = np.array([1.0, 0, 0]) if abs(nz[0]) < 0.9 else np.array([0, 1.0, 0])
    u = np.cross(nz, a)
    u /= np.linalg.norm(u)
    v = np.cross(nz, u)
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = center + radius * (np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * v) + 0.001 * nz
    verts = np.vstack([center + 0.001 * nz, ring]).astype(np.float32)
    faces = np.array([[0, 1 + i, 1 + (i + 1) % n] for i in range(n)], np.int32)
    return verts, faces


def box_edges(lo: npt.ArrayLike, hi: npt.ArrayLike) -> npt.NDArray[np.float32]:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    c = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    edges = [(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7), (0, 4), (1, 5), (2, 6), (3, 7)]
    return np.array([[c[a], c[b]] for a, b in edges], np.float32)


def wxyz_from_matrix(r: npt.NDArray) -> tuple[float, float, float, float]:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(r).as_quat()
    return (float(w), float(x), float(y), float(z))


def md(text: object) -> str:
    """Text from people or from the cell (labels, category names, user names, reasons) made safe to put in
    the dashboard's Markdown, which renders raw HTML: HTML and Markdown's special characters escaped."""
    return re.sub(r"([\\`*_{}\[\]|#~>])", r"\\\1", html.escape(str(text), quote=False))


def object_label(o: RankedObject, is_target: bool) -> str:
    """The text above an object: label and confidence, target / skipped / rejected marks."""
    text = f"{o.id}: {o.label} {o.label_confidence:.2f}"
    if is_target:
        text = "TARGET " + text
    if o.skipped:
        text += " (skipped)"
    if not o.pickable:
        text += " - not pickable"
    return text


def describe(ranking: Ranking, object_id: int, point: npt.ArrayLike | None) -> str:
    """Markdown saying what is at a clicked object/point: the nearest candidate's score and its three
    weighted terms, or why that candidate or the object was rejected."""
    o = ranking.object(object_id)
    if o is None:
        return "Background (no object)."
    lines = [f"**Object {o.id}**: {md(o.label)} ({o.label_confidence:.2f})"]
    if o.object.top_k:
        lines.append("top-k: " + ", ".join(f"{md(n)} {p:.2f}" for n, p in o.object.top_k))
    if o.rejected:
        lines.append(f"Not pickable: {md(o.rejected)}")
    cand = o.candidates
    wv = ranking.weights.as_array()
    if len(cand) and point is not None:
        i = int(np.argmin(np.linalg.norm(cand.points - np.asarray(point, np.float32), axis=1)))
        reason = REASONS[int(o.reason[i])]
        t = cand.terms[i].astype(float)
        if reason:
            lines.append(f"Nearest candidate #{i}: rejected, **{md(reason)}**")
            # Rejected and valid candidates lie side by side on an edge: also name the nearest valid one.
            ok = np.nonzero(o.reason == 0)[0]
            if len(ok):
                dist = np.linalg.norm(cand.points[ok] - np.asarray(point, np.float32), axis=1)
                j = int(ok[int(np.argmin(dist))])
                lines.append(f"Nearest valid candidate #{j} ({1e3 * float(dist.min()):.0f} mm away):")
                lines.append("\n" + score_table(cand.terms[j], wv) + "\n")
        else:
            lines.append(f"Nearest candidate #{i}:")
            lines.append("\n" + score_table(t, wv) + "\n")
    if o.pickable:
        lines.append(f"Best: {o.score(ranking.weights):.3f}")
    return "  \n".join(lines)


TERM_ROWS = (
    ("S<sub>θ</sub> surface angle", "w<sub>θ</sub>"),
    ("S<sub>d</sub> distance to the centroid", "w<sub>d</sub>"),
    ("S<sub>g</sub> graspable share of the cup", "w<sub>g</sub>"),
)
"""Eq. 2's terms as the dashboard names them (HTML subscripts: Markdown would eat `_` and `*`)."""


def score_table(t: npt.ArrayLike, w: npt.ArrayLike) -> str:
    """FinalScore (Eq. 2) of one candidate as a Markdown table: each term S, its weight w and the product,
    and the sum."""
    t, w = np.asarray(t, float), np.asarray(w, float)
    rows = ["| term | S | weight | w·S |", "| --- | --- | --- | --- |"]
    for (name, wname), s_, w_ in zip(TERM_ROWS, t, w, strict=True):
        rows.append(f"| {name} | {s_:.3f} | {wname} {w_:.2f} | {s_ * w_:.3f} |")
    rows.append(f"| **FinalScore** | | | **{float(t @ w):.3f}** |")
    return "\n".join(rows)


def overlay_image(frame: Any, result: PipelineResult, target: int | None, width: int = 320) -> np.ndarray:
    """The colour image with every mask tinted (target outlined), downscaled to `width`, (h, w, 3) uint8."""
    h, w = frame.color.shape[:2]
    size = (width, int(h * width / w))
    img = cv2.resize(frame.color, size, interpolation=cv2.INTER_AREA).astype(np.float32)
    ids = np.zeros((h, w), np.uint16)
    for o in result.objects:
        ids[o.mask] = o.id
    small = cv2.resize(ids, size, interpolation=cv2.INTER_NEAREST)
    pal = instance_colors(int(small.max()) + 1).astype(np.float32)
    m = small > 0
    img[m] = 0.55 * img[m] + 0.45 * pal[small[m]]
    out = img.astype(np.uint8)
    if target is not None:
        cnts, _ = cv2.findContours(
            (small == target).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE
        )
        cv2.drawContours(out, cnts, -1, (255, 0, 0), 2)
    return out
