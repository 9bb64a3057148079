"""Rigid transforms shared by the frame loader and the cell configuration (plain functions, any thread)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

RIGID_TOL = 1e-3
"""A rotation must be orthonormal within this (per entry of R R^T - I), with determinant +1."""


def rigid_problem(m: npt.ArrayLike) -> str:
    """Why `m` is not a finite rigid 4x4 transform ('' when it is one)."""
    try:
        a = np.asarray(m, dtype=np.float64)
    except (TypeError, ValueError):
        return "must be a 4x4 matrix of numbers"
    if a.shape != (4, 4) or not np.all(np.isfinite(a)):
        return f"must be a finite 4x4 matrix, got shape {a.shape}"
    r = a[:3, :3]
    if (
        np.abs(r @ r.T - np.eye(3)).max() > RIGID_TOL
        or np.linalg.det(r) <= 0
        or np.abs(a[3] - [0.0, 0.0, 0.0, 1.0]).max() > 1e-6
    ):
        return "must be a rigid transform (orthonormal rotation with determinant +1, last row 0 0 0 1)"
    return ""


def translation(t: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """A 4x4 transform that only translates by the 3-vector `t`."""
    m = np.eye(4)
    m[:3, 3] = np.asarray(t, dtype=np.float64)
    return m
