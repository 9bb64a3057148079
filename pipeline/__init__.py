"""Seg2Grasp perception: an RGB-D frame in, masks, suction grasps (SP_opt, NV_opt) and labels out.

The public API, imported lazily (so `python -m pipeline.config` and light commands stay light);
`pipeline.run.Pipeline` is the entry point. Stage modules: `fusion` (input preparation, Eq. 1), `segment`
(mask proposal), `filtering` (Alg. 1), `normals` and `grasping` (Alg. 2, Eq. 2), `classify` (labels).
`synthetic` renders analytic test scenes.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "CellConfig": "pipeline.config",
    "GraspConfig": "pipeline.config",
    "load_config": "pipeline.config",
    "ConfigError": "pipeline.errors",
    "FrameError": "pipeline.errors",
    "UserError": "pipeline.errors",
    "Frame": "pipeline.frame",
    "Intrinsics": "pipeline.frame",
    "load_frame": "pipeline.frame",
    "load_masks": "pipeline.frame",
    "save_frame": "pipeline.frame",
    "save_masks": "pipeline.frame",
    "REASONS": "pipeline.result",
    "Candidates": "pipeline.result",
    "ObjectResult": "pipeline.result",
    "PipelineResult": "pipeline.result",
    "Weights": "pipeline.result",
    "choose_target": "pipeline.result",
    "Pipeline": "pipeline.run",
    "synthetic_scene": "pipeline.synthetic",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'pipeline' has no attribute {name!r}")
