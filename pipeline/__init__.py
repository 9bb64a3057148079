"""Seg2Grasp perception: an RGB-D frame in, masks, suction grasps (SP_opt, NV_opt) and labels out.

The public API, imported lazily (so light commands stay light); `pipeline.run.Pipeline` is the entry point
(the configuration, the errors and the frame are the shared kernel's, `core`). Stage modules: `fusion`
(input preparation, Eq. 1), `segment` (mask proposal), `filtering` (Alg. 1), `normals` and `grasping`
(Alg. 2, Eq. 2), `classify` (labels). `synthetic` renders analytic test scenes.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "REASONS": "pipeline.result",
    "Candidates": "pipeline.result",
    "ObjectResult": "pipeline.result",
    "PipelineResult": "pipeline.result",
    "Weights": "pipeline.result",
    "Ranking": "pipeline.ranking",
    "RankedObject": "pipeline.ranking",
    "rank": "pipeline.ranking",
    "Pipeline": "pipeline.run",
    "synthetic_scene": "pipeline.synthetic",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'pipeline' has no attribute {name!r}")
