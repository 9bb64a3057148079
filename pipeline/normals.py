"""Fast image-space surface normals on the organised depth image (Alg. 2's preprocessing: NV_T).

No k-d tree and no per-point work: the depth image is smoothed with a validity-weighted box filter (an
integral image, `cv2.boxFilter`), its central differences Z_u, Z_v (spacing k pixels) give the tangents of
the organised cloud P(u, v) = Z (u - cx) / fx, Z (v - cy) / fy, Z), and their cross product
P_u x P_v is, up to a positive factor, the normal

    n = (fx Z_u, fy Z_v, -((u - cx) Z_u + (v - cy) Z_v + Z)),

which always points toward the camera (n . P = -Z^2 < 0). It is normalised to unit length.

A normal is invalid ((0, 0, 0) and `ok` False) where the smoothing window of the pixel or of any of its
four difference neighbours is not entirely valid (a one-sided window would bias the slope), or where a
difference spans a depth jump (the tangent is more than `max_stretch` times longer than the pixel
footprint: a surface steeper than about 80 degrees to the view, or two surfaces). No NaN leaves here.

Arrays: depth (H, W) float32 metres (0 = none); valid (H, W) bool; normals (H, W, 3) float32 in the
camera frame (OpenCV). A 640 x 576 frame takes a few milliseconds.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import numpy.typing as npt

from core.frame import Intrinsics


def smooth_depth(
    depth: npt.NDArray[np.floating], valid: npt.NDArray[np.bool_], smooth_px: int = 5
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.bool_]]:
    """The validity-weighted box-filtered depth, (H, W) float32 (0 where no pixel of the window is valid),
    and where its window was entirely valid, (H, W) bool. `smooth_px` is the window's side (1 = none)."""
    z = np.where(valid, depth, 0).astype(np.float32)
    if smooth_px <= 1:
        return z, valid.copy()
    size = (int(smooth_px), int(smooth_px))
    den = cv2.boxFilter(valid.astype(np.float32), -1, size, normalize=False, borderType=cv2.BORDER_CONSTANT)
    num = cv2.boxFilter(z, -1, size, normalize=False, borderType=cv2.BORDER_CONSTANT)
    smoothed = np.divide(num, den, out=np.zeros_like(den), where=den > 0)
    return smoothed, den >= smooth_px * smooth_px - 0.5  # a one-sided window would bias a slope


def smoothed_cloud(
    depth: npt.NDArray[np.floating], valid: npt.NDArray[np.bool_], intrinsics: Intrinsics, smooth_px: int = 5
) -> npt.NDArray[np.float32]:
    """The organised camera-frame cloud of the box-filtered depth, (H, W, 3) float32, (0, 0, 0) where the
    depth is invalid: Alg. 2's "filtered" P_T, which the cup-support test samples."""
    z, _ = smooth_depth(depth, valid, smooth_px)
    z = np.where(valid, z, np.float32(0))
    h, w = z.shape
    u = ((np.arange(w, dtype=np.float32) - np.float32(intrinsics.cx)) / np.float32(intrinsics.fx))[None, :]
    v = ((np.arange(h, dtype=np.float32) - np.float32(intrinsics.cy)) / np.float32(intrinsics.fy))[:, None]
    return np.stack([z * u, z * v, z], axis=-1)


def estimate_normals(
    depth: npt.NDArray[np.floating],
    valid: npt.NDArray[np.bool_],
    intrinsics: Intrinsics,
    spacing_px: int = 2,
    smooth_px: int = 5,
    max_stretch: float = 5.0,
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.bool_]]:
    """Unit normals in the camera frame, (H, W, 3) float32, pointing toward the camera, and their validity.

    `spacing_px` is k of the central differences; `smooth_px` the box filter's side (odd, 1 = none).
    """
    h, w = valid.shape
    k = int(spacing_px)
    z, full = smooth_depth(depth, valid, smooth_px)

    ys, xs = slice(k, h - k), slice(k, w - k)
    zc = z[ys, xs]
    zu = (z[ys, 2 * k :] - z[ys, : w - 2 * k]) * np.float32(0.5 / k)
    zv = (z[2 * k :, xs] - z[: h - 2 * k, xs]) * np.float32(0.5 / k)
    uc = (np.arange(k, w - k, dtype=np.float32) - np.float32(intrinsics.cx))[None, :]
    vc = (np.arange(k, h - k, dtype=np.float32) - np.float32(intrinsics.cy))[:, None]
    nx = np.float32(intrinsics.fx) * zu
    ny = np.float32(intrinsics.fy) * zv
    nz = -(uc * zu + vc * zv + zc)
    norm = np.sqrt(nx * nx + ny * ny + nz * nz)

    ok_in = (
        full[ys, xs] & full[ys, 2 * k :] & full[ys, : w - 2 * k] & full[2 * k :, xs] & full[: h - 2 * k, xs]
    )
    # Depth-jump test: |P_u| ~ sqrt((Z / fx)^2 + Z_u^2) > max_stretch Z / fx, i.e. |Z_u| fx > s Z.
    s = np.float32(math.sqrt(max(max_stretch**2 - 1.0, 0.0)))
    ok_in &= np.abs(zu) * np.float32(intrinsics.fx) < s * zc
    ok_in &= np.abs(zv) * np.float32(intrinsics.fy) < s * zc
    ok_in &= norm > 0
    inv = np.divide(np.float32(1.0), norm, out=np.zeros_like(norm), where=ok_in)
    n = np.zeros((h, w, 3), np.float32)
    n[ys, xs, 0] = nx * inv
    n[ys, xs, 1] = ny * inv
    n[ys, xs, 2] = nz * inv
    ok = np.zeros((h, w), bool)
    ok[ys, xs] = ok_in
    return n, ok


def scale_for(depth: npt.NDArray[np.floating], valid: npt.NDArray[np.bool_]) -> tuple[int, int]:
    """(spacing_px, smooth_px) for a frame: (2, 5) up to a median depth of 0.8 m, (3, 7) beyond, where the
    depth noise (which grows with z^2) needs a longer baseline and more smoothing."""
    if not np.any(valid):
        return 2, 5
    z = float(np.median(depth[valid][:: max(1, int(valid.sum()) // 20000)]))
    return (2, 5) if z <= 0.8 else (3, 7)


def rotate_normals(
    normals: npt.NDArray[np.float32], rotation: npt.NDArray[np.floating] | None
) -> npt.NDArray[np.float32]:
    """Normals (H, W, 3) expressed in another frame by a 3x3 rotation (None: unchanged); zero normals
    stay zero. One coordinate plane at a time (faster than an (H, W, 3) matrix product)."""
    if rotation is None:
        return normals
    r = np.asarray(rotation, np.float32)
    x, y, z = normals[..., 0], normals[..., 1], normals[..., 2]
    out = np.empty_like(normals, dtype=np.float32)
    for i in range(3):
        out[..., i] = r[i, 0] * x + r[i, 1] * y + r[i, 2] * z
    return out
