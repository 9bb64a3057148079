"""The demo's labels hold: `seg2grasp serve` teaches the simulator's teaching heaps before the controller
classifies its first frame, and after a pick every object that did not move keeps its label."""

from __future__ import annotations

import numpy as np
import pytest
from dashboard_helpers import dashboard_config, wait_for

from app.commands.serve import _teach_untaught_sim_classifier
from app.control import commands as cmds
from app.server import DashboardServer, build_cell
from pipeline.run import Pipeline

pytestmark = pytest.mark.slow


def labels_and_places(snap) -> dict[int, tuple[str, np.ndarray]]:
    """Ground-truth object id -> (label, true position) of the snapshot's frame (masks are the true ones)."""
    truth = snap.frame.gt_objects or {}
    return {o.id: (o.label, np.asarray(truth[str(o.id)]["position"])) for o in snap.ranking.objects}


def test_unmoved_objects_keep_their_labels_across_a_pick(tmp_path, capsys):
    cfg = dashboard_config(tmp_path)
    cell = build_cell(cfg, level="easy", seed=0, time_scale=0.0)
    pipeline = Pipeline(cfg)
    _teach_untaught_sim_classifier(cfg, pipeline.classifier, None)  # as `seg2grasp serve` does, first
    assert "taught the classifier" in capsys.readouterr().out
    server = DashboardServer(
        cfg, cell, port=0, pipeline=pipeline, camera_period_s=1e6, ground_truth_masks=True
    )
    try:
        c = server.controller
        wait_for(lambda: c.snapshot().plan is not None, 60, lambda: f"a plan ({c.picking.refusal})")
        first = c.snapshot()
        before = labels_and_places(first)
        assert sum(label != "unknown" for label, _ in before.values()) >= len(before) // 2  # it was taught
        assert c.submit(cmds.Approve(first.plan.id), None).code == 202
        wait_for(lambda: c.snapshot().frame_id > first.frame_id, 120, "the frame after the pick")
        after = labels_and_places(c.snapshot())
        unmoved = [i for i in after if i in before and np.linalg.norm(after[i][1] - before[i][1]) < 0.005]
        assert len(unmoved) >= 3
        assert {i: after[i][0] for i in unmoved} == {i: before[i][0] for i in unmoved}
    finally:
        server.close()
