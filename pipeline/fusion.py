"""Input preparation (paper: Input Preparation): the valid-depth mask, the fused input I of Eq. 1 and the
workspace mask.

Eq. 1: S'_D = 1 - (S_D - S_Dmin) / (S_Dmax - S_Dmin), with the minimum and maximum taken over the pixels
that have a depth reading; the fused input is I = S_C * S'_D (colour scaled to [0, 1]). Pixels without a
reading are 0 in I, so a hole never looks like the nearest surface.

Hole filling (`camera.fill_holes_px`, off by default: the paper does none): a depth camera loses most
readings on dark surfaces (and near depth steps); `fill_holes` gives a pixel without a reading the mean of
the readings in the window around it, but only where enough of the window has readings and those readings
span less than the segmenter's depth-jump threshold, so a hole is never bridged across a step.

The workspace box (the bin volume) is given in the world frame. A frame without `T_world_camera` has no
world frame, so the workspace cannot be applied: every valid pixel counts as inside (and the result says
so through `workspace_applies`).

Arrays: depth (H, W) metres; colour (H, W, 3) uint8 RGB; points (H, W, 3) metres; masks (H, W) bool.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from core.config import WorkspaceConfig
from core.frame import Frame


def valid_depth(depth: npt.NDArray[np.floating]) -> npt.NDArray[np.bool_]:
    """Pixels with a depth reading: finite and positive, (H, W)."""
    d = np.asarray(depth)
    with np.errstate(invalid="ignore"):
        return np.isfinite(d) & (d > 0)


FILL_MIN_READINGS = 6
"""`fill_holes`: a hole is filled only from at least this many readings in its window (a dark surface keeps
about 30 % of its readings: a 7 x 7 window of it has about 15)."""
FILL_TOLERANCE = 0.25
"""`fill_holes`: the readings' RMS distance from their fitted plane, and the plane's depth change per pixel,
must stay within this share of the depth-jump threshold (2 mm at 0.5 m by default): the noise of a
continuous surface, and a surface tilted less than about 63 deg (Alg. 2 refuses beyond 50 deg); a window
across a step either fits no plane or a steeper one."""


def fill_holes(depth: npt.NDArray[np.floating], window_px: int, jump_m: float) -> npt.NDArray[np.float32]:
    """`depth` (H, W) with its holes filled where the surface around them is continuous, as a new array.

    For a pixel without a reading, a plane z = a + b dx + c dy (dx, dy a reading's column and row offsets
    from the pixel) is fitted by least squares to the readings in the `window_px` x `window_px` window
    around it (window sums of the moments, no loop). The hole gets the plane's depth at the pixel when
    there are at least FILL_MIN_READINGS readings, some on each side of it (left, right, above, below: the
    hole is enclosed), the fit is well posed, the readings lie within
    t = FILL_TOLERANCE x `jump_m` x (z / 0.5 m) of the plane (RMS) and the plane changes by at most t per
    pixel: a window across a depth step fits no such plane, so a hole there keeps its hole. The value is
    kept within the window's readings. Readings are never changed. An even `window_px` is taken as the
    next odd size; `window_px` < 2: the depth unchanged (as float32)."""
    d = np.asarray(depth, np.float32)
    valid = valid_depth(d)
    if window_px < 2 or valid.all() or not valid.any():
        return d.copy()
    k = int(window_px) | 1  # odd: the window is centred on the pixel
    v = valid.astype(np.float32)
    z0 = float(np.median(d[valid]))
    z = np.where(valid, d - np.float32(z0), np.float32(0.0))  # small numbers: float32 sums stay exact enough
    one = np.ones(k, np.float32)
    off = np.arange(k, dtype=np.float32) - np.float32((k - 1) / 2)  # a reading's offset from the pixel

    def win(a: npt.NDArray[np.float32], kx: npt.NDArray[np.float32], ky: npt.NDArray[np.float32]) -> Any:
        """sum over the window of a(q) kx(dx) ky(dy), dx, dy the offsets of q from the pixel."""
        return cv2.sepFilter2D(a, cv2.CV_32F, kx, ky, borderType=cv2.BORDER_CONSTANT)

    n = win(v, one, one)
    todo = ~valid & (n >= FILL_MIN_READINGS)
    # Enclosed holes only: readings on every side (left, right, above, below the pixel), so a hole at the
    # border of a surface (a part's edge over a floor whose readings are lost too) does not grow the part.
    before, after = (off < 0).astype(np.float32), (off > 0).astype(np.float32)
    for kx, ky in ((before, one), (after, one), (one, before), (one, after)):
        todo &= win(v, kx, ky) >= 1
    if not todo.any():
        return d.copy()
    sq = off * off
    m = {name: win(a, kx, ky)[todo].astype(np.float64) for name, a, kx, ky in (
        ("x", v, off, one), ("y", v, one, off), ("xx", v, sq, one), ("yy", v, one, sq), ("xy", v, off, off),
        ("z", z, one, one), ("xz", z, off, one), ("yz", z, one, off), ("zz", z * z, one, one),
    )}  # fmt: skip
    cnt = n[todo].astype(np.float64)
    rows, cols = np.nonzero(todo)
    # Centred moments about the readings' mean (offsets from the pixel, so the pixel itself is at 0, 0).
    mx, my, mz = m["x"] / cnt, m["y"] / cnt, m["z"] / cnt
    sxx, syy, sxy = m["xx"] - cnt * mx * mx, m["yy"] - cnt * my * my, m["xy"] - cnt * mx * my
    sxz, syz, szz = m["xz"] - cnt * mx * mz, m["yz"] - cnt * my * mz, m["zz"] - cnt * mz * mz
    det = sxx * syy - sxy * sxy
    ok = det > 1e-6 * np.maximum(sxx + syy, 1e-12) ** 2
    det = np.where(ok, det, 1.0)
    b = (sxz * syy - syz * sxy) / det
    c = (syz * sxx - sxz * sxy) / det
    rss = np.maximum(szz - b * sxz - c * syz, 0.0)
    rms = np.sqrt(rss / cnt)
    value = z0 + mz - b * mx - c * my
    tol = FILL_TOLERANCE * (jump_m / 0.5) * (z0 + mz)
    box = np.ones((k, k), np.uint8)
    lo = cv2.erode(np.where(valid, d, np.float32(np.inf)), box, borderValue=float("inf"))
    hi = cv2.dilate(np.where(valid, d, np.float32(0.0)), box)
    value = np.clip(value, lo[rows, cols], hi[rows, cols])
    keep = ok & (rms <= tol) & (b * b + c * c <= tol * tol)
    out = d.copy()
    out[rows[keep], cols[keep]] = value[keep].astype(np.float32)
    return out


def inverted_depth(depth: npt.NDArray[np.floating], valid: npt.NDArray[np.bool_]) -> npt.NDArray[np.float32]:
    """S'_D of Eq. 1, (H, W) float32 in [0, 1]: 1 at the nearest valid pixel, 0 at the farthest and at
    every invalid pixel. A frame whose valid depths are all equal gives 1 on every valid pixel."""
    d = np.asarray(depth, np.float32)
    if not np.any(valid):
        return np.zeros(d.shape, np.float32)
    vals = d[valid]
    d_min = float(vals.min())
    d_max = float(vals.max())
    span = d_max - d_min
    if span > 0:
        inv = np.float32(1.0) - (d - np.float32(d_min)) * np.float32(1.0 / span)
    else:
        inv = np.ones_like(d)
    return np.where(valid, inv, np.float32(0.0)).astype(np.float32, copy=False)


def fused_input(
    color: npt.NDArray[np.uint8], depth: npt.NDArray[np.floating], valid: npt.NDArray[np.bool_] | None = None
) -> npt.NDArray[np.float32]:
    """Eq. 1's network input I = S_C * S'_D, (H, W, 3) float32 in [0, 1] (colour divided by 255)."""
    if valid is None:
        valid = valid_depth(depth)
    inv = inverted_depth(depth, valid)
    return (color.astype(np.float32) / 255.0) * inv[..., None]


def workspace_mask(
    points_world: npt.NDArray[np.floating],
    valid: npt.NDArray[np.bool_],
    workspace: WorkspaceConfig,
    has_pose: bool,
) -> npt.NDArray[np.bool_]:
    """Valid pixels whose world point lies inside the workspace box, (H, W).

    Without a camera pose (`has_pose` False) there is no world frame and no restriction: the valid mask.
    """
    if not has_pose:
        return valid.copy()
    lo = np.asarray(workspace.min, dtype=np.float32)
    hi = np.asarray(workspace.max, dtype=np.float32)
    inside = np.all((points_world >= lo) & (points_world <= hi), axis=-1)
    return inside & valid


def prepare(frame: Frame, workspace: WorkspaceConfig) -> PreparedInput:
    """Everything the stages after input preparation need from a frame (computed once per frame).

    The cloud is built one coordinate plane at a time ((H, W) arrays), which is several times faster than
    (H, W, 3) matrix products.
    """
    valid = valid_depth(frame.depth)
    depth = np.where(valid, frame.depth, 0).astype(np.float32)
    k = frame.intrinsics
    h, w = depth.shape
    u = ((np.arange(w, dtype=np.float32) - np.float32(k.cx)) / np.float32(k.fx))[None, :]
    v = ((np.arange(h, dtype=np.float32) - np.float32(k.cy)) / np.float32(k.fy))[:, None]
    cam = (depth * u, depth * v, depth)  # zero where invalid, since depth is
    points_camera = np.stack(cam, axis=-1)
    has_pose = frame.T_world_camera is not None
    if has_pose:
        pose = np.asarray(frame.T_world_camera, np.float32)
        vf = valid.astype(np.float32)
        world = tuple(
            (pose[i, 0] * cam[0] + pose[i, 1] * cam[1] + pose[i, 2] * cam[2] + pose[i, 3]) * vf
            for i in range(3)
        )
        points = np.stack(world, axis=-1)
        lo, hi = workspace.min, workspace.max
        inside = valid.copy()
        for i in range(3):
            inside &= (world[i] >= np.float32(lo[i])) & (world[i] <= np.float32(hi[i]))
    else:
        points = points_camera
        inside = valid.copy()
    return PreparedInput(
        valid=valid,
        depth=depth,
        fused=fused_input(frame.color, depth, valid),
        points_camera=points_camera,
        points=points,
        workspace=inside,
        workspace_applies=has_pose,
    )


@dataclass(frozen=True)
class PreparedInput:
    """The prepared arrays of one frame. Read-only once built; safe to share between threads."""

    valid: npt.NDArray[np.bool_]
    """Pixels with a depth reading, (H, W)."""
    depth: npt.NDArray[np.float32]
    """Depth in metres with invalid pixels set to 0, (H, W)."""
    fused: npt.NDArray[np.float32]
    """Eq. 1's fused input I, (H, W, 3) float32 in [0, 1]."""
    points_camera: npt.NDArray[np.float32]
    """Organised cloud in the camera frame, (H, W, 3); invalid pixels (0, 0, 0)."""
    points: npt.NDArray[np.float32]
    """Organised cloud in result coordinates (world with a pose, else camera), (H, W, 3)."""
    workspace: npt.NDArray[np.bool_]
    """Valid pixels inside the workspace box (every valid pixel without a pose), (H, W)."""
    workspace_applies: bool
    """Whether the workspace box restricted anything (False: the frame has no world pose)."""
