"""What the controller publishes: `Snapshot`, one consistent, immutable view of the cell after one change
(listeners draw it on any thread), and `PipelineLike`, what the controller needs of the perception
pipeline."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from app.control.calibration import CalibrationView
from app.control.commands import Mode
from core.config import GraspConfig
from core.frame import Frame
from pipeline.ranking import Ranking
from pipeline.result import PipelineResult, Weights
from robot.executor import ExecutorStatus
from robot.planning import PickPlan


class PipelineLike(Protocol):
    classifier: Any

    def run(self, frame: Frame, masks: np.ndarray | None = None) -> PipelineResult: ...

    def regrasp(self, frame: Frame, result: PipelineResult, grasp_cfg: GraspConfig) -> PipelineResult: ...


@dataclass(frozen=True)
class Snapshot:
    """What listeners draw: one consistent, immutable view of the cell after one change."""

    frame_id: int
    frame: Frame | None
    ranking: Ranking | None
    executor: ExecutorStatus
    plan: PickPlan | None
    """The plan offered for this frame, or on a replayed frame the preview that cannot be approved."""
    dry_run: bool
    """The frame is replayed: `plan` shows what would have been planned, and cannot be executed."""
    refusal: str | None
    """Why no plan is offered for the target (a planning refusal), or None."""
    grasp: GraspConfig
    mode: Mode
    frozen: bool
    source: str
    """"cell", or "replay <recording> frame i of n"."""
    changed: str
    """What changed: "frame", "rerank", "plan", "status", "calibration" (only the Calibrate tab's view)."""
    calibration: CalibrationView | None = None
    """The hand-eye calibration's state (`app.control.calibration`)."""

    @property
    def result(self) -> PipelineResult | None:
        return self.ranking.result if self.ranking is not None else None

    @property
    def target(self) -> int | None:
        return self.ranking.target if self.ranking is not None else None

    @property
    def weights(self) -> Weights | None:
        return self.ranking.weights if self.ranking is not None else None
