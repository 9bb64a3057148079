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
    "off_centre": (150, 170, 30),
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


LABEL_PX = (6.5, 18.0)
"""A label's size on screen: pixels per character and its height (viser draws labels at a fixed size)."""


def project(
    points: npt.ArrayLike, eye: npt.ArrayLike, look: npt.ArrayLike, fov_y: float, height_px: float
) -> npt.NDArray[np.float64]:
    """World points (N, 3) to screen pixels (N, 2) relative to the canvas centre (x right, y down) of a
    camera at `eye` looking at `look` with +z up."""
    p, e = np.atleast_2d(np.asarray(points, float)), np.asarray(eye, float)
    f = np.asarray(look, float) - e
    f /= np.linalg.norm(f)
    r = np.cross(f, (0.0, 0.0, 1.0))
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    rel = p - e
    depth = np.maximum(rel @ f, 1e-6)
    scale = (height_px / 2.0) / np.tan(fov_y / 2.0)
    return np.stack([(rel @ r) / depth * scale, -(rel @ u) / depth * scale], -1)


def declutter(
    anchors: npt.ArrayLike,
    texts: list[str],
    eye: npt.ArrayLike,
    look: npt.ArrayLike,
    fixed: list[tuple[npt.ArrayLike, str]] = (),  # type: ignore[assignment]
    fov_y: float = np.deg2rad(75.0),
    height_px: float = 800.0,
    step_m: float = 0.025,
    max_lift_m: float = 0.2,
) -> npt.NDArray[np.float64]:
    """Label positions (N, 3) that do not overlap on screen in the view from `eye` to `look`: in order,
    each label is lifted by `step_m` until its box clears the boxes placed before it and the `fixed`
    labels' (position, text), at most `max_lift_m`. The order of `texts` is their priority."""
    out = np.array(anchors, float).reshape(-1, 3)
    w_char, h = LABEL_PX

    def box(pos: np.ndarray, text: str) -> tuple[float, float, float, float]:
        (x, y), half = project(pos, eye, look, fov_y, height_px)[0], (w_char * len(text) + 8.0) / 2.0
        return x - half, y - h / 2.0, x + half, y + h / 2.0

    def clear(b: tuple[float, float, float, float], others: list[tuple[float, float, float, float]]) -> bool:
        return all(b[2] <= o[0] or o[2] <= b[0] or b[3] <= o[1] or o[3] <= b[1] for o in others)

    placed = [box(np.asarray(p, float), t) for p, t in fixed]
    for i, text in enumerate(texts):
        lift = 0.0
        while True:
            b = box(out[i] + (0.0, 0.0, lift), text)
            if clear(b, placed) or lift + step_m > max_lift_m + 1e-9:
                break
            lift += step_m
        out[i, 2] += lift
        placed.append(b)
    return out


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


def image_turns(T_world_camera: np.ndarray | None, view_forward: np.ndarray | None) -> int:
    """Quarter turns (for `np.rot90`) that put the camera image the way the 3-D view shows the scene: the
    image's up is the world direction nearest the view's forward (away from the viewer, on the floor)."""
    if T_world_camera is None or view_forward is None:
        return 0
    f = np.asarray(view_forward, float)[:2]
    if np.linalg.norm(f) < 1e-9:
        return 0
    R = np.asarray(T_world_camera, float)[:3, :3]
    # Image up is -v (camera -y); after k counter-clockwise quarter turns it is the world direction of
    # -y rotated by k * 90 degrees about the optical axis: -y, +x, +y, -x.
    ups = [-R[:, 1], R[:, 0], R[:, 1], -R[:, 0]]
    return int(np.argmax([float(u[:2] @ f) for u in ups]))


def overlay_image(
    frame: Any,
    result: PipelineResult,
    target: int | None,
    width: int = 320,
    view_forward: np.ndarray | None = None,
) -> np.ndarray:
    """The colour image with every mask tinted and outlined in its colour and numbered with its object id,
    the target outlined red, downscaled to `width` and turned as the 3-D view looks at the scene (see
    `image_turns`; `view_forward` the 3-D view's forward direction in the world), (h, w, 3) uint8."""
    h, w = frame.color.shape[:2]
    size = (width, int(h * width / w))
    img = cv2.resize(frame.color, size, interpolation=cv2.INTER_AREA).astype(np.float32)
    ids = np.zeros((h, w), np.uint16)
    for o in result.objects:
        ids[o.mask] = o.id
    small = cv2.resize(ids, size, interpolation=cv2.INTER_NEAREST)
    k = image_turns(frame.T_world_camera, view_forward)
    img, small = np.ascontiguousarray(np.rot90(img, k)), np.ascontiguousarray(np.rot90(small, k))
    pal = instance_colors(int(small.max()) + 1)
    m = small > 0
    img[m] = 0.6 * img[m] + 0.4 * pal[small[m]].astype(np.float32)
    out = img.astype(np.uint8)
    for oid in np.unique(small[m]):
        mask = (small == oid).astype(np.uint8)
        cnts, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        own = oid == target
        colour = (255, 0, 0) if own else tuple(int(c) for c in pal[oid])
        cv2.drawContours(out, cnts, -1, colour, 2 if own else 1)
    for oid in np.unique(small[m]):
        rows, cols = np.nonzero(small == oid)
        at = (int(cols.mean()) - 5, int(rows.mean()) + 4)
        text = str(int(oid))
        cv2.putText(out, text, at, cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(out, text, at, cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
    return out
