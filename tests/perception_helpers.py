"""Scenes and helpers shared by the perception tests: analytic objects rendered by `pipeline.synthetic`."""

from __future__ import annotations

import math

import numpy as np

from core.config import CellConfig
from core.frame import Frame
from pipeline.ranking import Ranking, rank
from pipeline.result import Weights
from pipeline.run import Pipeline
from pipeline.synthetic import Box, Cylinder, Sphere, default_intrinsics, look_down_pose, render

SMALL = default_intrinsics(320, 288)
"""A half-size camera (fx = 252 px): about 2 mm per pixel at 0.5 m, fast to render."""


def box(x: float, y: float, sx: float, sy: float, sz: float, yaw: float = 0.0, z0: float = 0.0) -> Box:
    """A box resting at height z0 (floor: 0), centred at (x, y), sizes in metres."""
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return Box(np.array([x, y, z0 + sz / 2]), rot, np.array([sx / 2, sy / 2, sz / 2]))


def tilted_box(x: float, y: float, sx: float, sy: float, sz: float, tilt_deg: float, z: float) -> Box:
    """A box whose top face is tilted by `tilt_deg` about world x, centred at height z."""
    a = math.radians(tilt_deg)
    rot = np.array([[1.0, 0.0, 0.0], [0.0, math.cos(a), -math.sin(a)], [0.0, math.sin(a), math.cos(a)]])
    return Box(np.array([x, y, z]), rot, np.array([sx / 2, sy / 2, sz / 2]))


def lying_cylinder(x: float, y: float, radius: float, length: float, yaw: float = 0.0) -> Cylinder:
    axis = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    return Cylinder(np.array([x, y, radius]), axis, radius, length / 2)


def standing_cylinder(x: float, y: float, radius: float, height: float) -> Cylinder:
    return Cylinder(np.array([x, y, height / 2]), np.array([0.0, 0.0, 1.0]), radius, height / 2, "bottle")


def sphere(x: float, y: float, radius: float) -> Sphere:
    return Sphere(np.array([x, y, radius]), radius)


def scene(
    *objects: Box | Cylinder | Sphere, small: bool = True, seed: int = 0, noise_m: float = 0.001
) -> Frame:
    """Render objects (ids 1..N) in the bin, camera 0.5 m above the floor's centre looking down."""
    return render(list(objects), SMALL if small else None, look_down_pose(0.5), noise_m=noise_m, seed=seed)


def config(**grasp: float) -> CellConfig:
    """The default cell configuration with some grasp fields changed."""
    cfg = CellConfig()
    for key, value in grasp.items():
        setattr(cfg.grasp, key, value)
    return cfg


def ranked(
    pipeline: Pipeline, frame: Frame, masks: np.ndarray | None = None, weights: Weights | None = None
) -> Ranking:
    """Perception on `frame`, then the ranking under `weights` (default: the pipeline's cell file's)."""
    w = weights if weights is not None else Weights.from_config(pipeline.cfg.grasp)
    return rank(pipeline.run(frame, masks), w)
