"""Seg2Grasp perception: an RGB-D frame in, masks, suction grasps (SP_opt, NV_opt) and labels out.

The public API; `pipeline.run.Pipeline` is the entry point. Stage modules: `fusion` (input preparation,
Eq. 1), `segment` (mask proposal), `filtering` (Alg. 1), `normals` and `grasping` (Alg. 2, Eq. 2),
`classify` (labels). `synthetic` renders analytic test scenes.
"""

from __future__ import annotations

from pipeline.config import CellConfig, GraspConfig, load_config
from pipeline.errors import ConfigError, FrameError, UserError
from pipeline.frame import Frame, Intrinsics, load_frame, load_masks, save_frame, save_masks
from pipeline.result import REASONS, Candidates, ObjectResult, PipelineResult, Weights, choose_target
from pipeline.run import Pipeline

__all__ = [
    "REASONS",
    "Candidates",
    "CellConfig",
    "ConfigError",
    "Frame",
    "FrameError",
    "GraspConfig",
    "Intrinsics",
    "ObjectResult",
    "Pipeline",
    "PipelineResult",
    "UserError",
    "Weights",
    "choose_target",
    "load_config",
    "load_frame",
    "load_masks",
    "save_frame",
    "save_masks",
]
