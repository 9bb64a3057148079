"""The bench: metrics helpers, the break rule's limits, and a short episode through the command line."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "osmesa")

import json
import math

import numpy as np
import pytest

from app.cli import main
from core.config import CellConfig
from pipeline.metrics import segmentation_counts
from sim.bench import clamp_tilt
from sim.levels import make_heap
from sim.suction import BreakRule, rigid_ring


def test_break_rule_limits_match_the_measured_cases() -> None:
    rule = BreakRule(rigid_ring(0.015), 50.0)
    assert rule.vacuum_force == pytest.approx(35.34, abs=0.01)
    g = 9.81
    assert rule.violated(np.array([0, 0, -2.0 * g, 0, 0, 0])) is None  # a centred 2 kg box holds
    assert rule.violated(np.array([0, 0, -5.0 * g, 0, 0, 0])) == "vacuum"  # a centred 5 kg box pulls off
    assert rule.violated(np.array([0, 0, -0.5 * g, 0.5 * g * 0.09, 0, 0])) == "bending"  # 9 cm off centre
    assert rule.violated(np.array([12.0, 0, -2.0, 0, 0, 0])) == "friction"
    assert rule.violated(np.array([0, 0, -2.0, 0, 0, 0.2])) == "torsion"


def test_segmentation_counts_use_iou_and_the_area_tolerance() -> None:
    gt = np.zeros((20, 20), np.uint16)
    gt[0:10, 0:10] = 1  # 100 px
    gt[10:20, 10:20] = 2  # 100 px
    gt[0:5, 15:20] = 3  # 25 px: under the minimum area, not counted
    pred = np.zeros_like(gt)
    pred[0:10, 0:9] = 7  # 90 px inside object 1: IoU 0.9, area -10 % -> segmented
    pred[10:20, 10:20] = 8
    pred[10:20, 5:10] = 8  # object 2 merged with background: 150 px, IoU 0.67 but area +50 % -> not
    assert segmentation_counts(gt, pred, min_area=50) == (1, 2)
    assert segmentation_counts(gt, gt, min_area=10) == (3, 3)


def test_clamp_tilt() -> None:
    n = clamp_tilt(np.array([1.0, 0.0, 0.2]), 35.0)
    assert math.degrees(math.acos(n[2])) == pytest.approx(35.0)
    assert np.allclose(clamp_tilt(np.array([0.0, 0.0, -1.0]), 35.0), [0, 0, 1])


@pytest.mark.slow
def test_a_short_easy_bench_run_gives_consistent_json(capsys) -> None:
    rc = main(["bench", "--level", "easy", "--sets", "1", "--seed", "0", "--max-attempts", "3", "--json"])
    assert rc == 0
    doc = json.loads(capsys.readouterr().out)
    required = {
        "level", "sets", "attempts", "successes", "objects", "removed", "pr", "or", "sr",
        "label_accuracy", "picks_per_hour", "perception_ms_median", "per_set",
    }  # fmt: skip
    assert required <= set(doc)
    assert doc["level"] == "easy" and doc["sets"] == 1 and len(doc["per_set"]) == 1
    s = doc["per_set"][0]
    assert 1 <= doc["attempts"] <= 3 and doc["attempts"] == s["attempts"]
    assert doc["successes"] <= doc["attempts"] and doc["removed"] == doc["successes"]
    # EASY is one layer released at rest inside the walls: every object of the heap is in the bin at the start
    assert doc["objects"] == s["objects"] == s["heap_objects"] == len(make_heap("easy", 0))
    assert doc["pr"] == pytest.approx(doc["successes"] / doc["attempts"], abs=1e-3)
    assert doc["or"] == pytest.approx(doc["removed"] / doc["objects"], abs=1e-3)
    assert 0.0 <= doc["sr"] <= 1.0 and s["visible"] >= doc["attempts"]
    assert sum(s["failures"].values()) >= doc["attempts"] - doc["successes"]
    assert doc["perception_ms_median"] > 0 and (doc["picks_per_hour"] > 0) == (doc["successes"] > 0)


def test_the_attempt_log_records_the_lever_arm_and_where_a_part_was_lost() -> None:
    from sim.bench import Bench

    bench = Bench(CellConfig())
    log: list[dict] = []
    try:
        rec = bench.run_set("easy", 0, max_attempts=3, log=log)
    finally:
        bench.close()
    assert len(log) == rec["attempts"] == 3
    for r in log:
        # What perception knew of the target: EASY's parts lie alone, nothing covers them; the overhang and
        # the wall gap are computed only for their preferences, off in the defaults.
        assert r["occluded"] == pytest.approx(0.0, abs=0.05)
        assert r["overhang"] == 0.0 and r["wall_gap_m"] is None
        if r["object"] is None:  # nothing sealed: no part, no lever arm
            assert r["com_offset_m"] is None
            continue
        # EASY's parts lie alone on a grid: the suction point is near the perceived centroid, and the true
        # centre of mass is a few centimetres from it at most, below the surface.
        assert 0.0 <= r["centroid_offset_m"] < 0.03 and 0.0 <= r["com_offset_m"] < 0.05
        assert r["com_below_m"] > 0.0
        if r["reason"] == "ok":
            assert r["phase"] is None and r["break_wrench"] is None and r["break_contacts"] is None


def test_bench_rejects_bad_flags(capsys) -> None:
    assert main(["bench", "--sets", "0"]) == 2
    assert "--sets" in capsys.readouterr().err
    assert main(["bench", "--drop-jitter-m", "0.5"]) == 2
    assert "--drop-jitter-m" in capsys.readouterr().err


@pytest.mark.slow
def test_a_set_counts_the_objects_in_the_bin_when_it_starts() -> None:
    # A MEDIUM heap can hold more than the small white box: `objects` is what the bin held when the set
    # started, the same count as the same heap built again on this machine (a build is reproducible here).
    from sim.bench import Bench
    from sim.cell import SimCell

    cfg = CellConfig()
    bench = Bench(cfg)
    try:
        rec = bench.run_set("medium", 4, bin="white", max_attempts=1)
    finally:
        bench.close()
    cell = SimCell(cfg, "medium", 4, "white", time_scale=0.0)
    try:
        in_bin = len(cell.remaining_objects())
    finally:
        cell.close()
    assert rec["heap_objects"] == len(make_heap("medium", 4)) and rec["objects"] == in_bin
    assert rec["attempts"] == 1 and rec["or"] == pytest.approx(rec["removed"] / in_bin, abs=1e-3)


def test_the_baselines_skip_points_near_a_remembered_failure() -> None:
    from pipeline.memory import FailureMemory
    from pipeline.ranking import rank
    from pipeline.result import Weights
    from pipeline.run import Pipeline
    from pipeline.synthetic import synthetic_scene
    from sim.bench import choose

    frame = synthetic_scene(6, 3, width=320, height=288)
    with Pipeline(CellConfig()) as p:
        result = rank(p.run(frame, frame.gt_masks), Weights())
    memory = FailureMemory()
    for planner in ("highest-point", "mask-centroid"):
        first = choose(result, planner, CellConfig())
        assert first is not None
        memory.clear()
        memory.record(first.point, success=False, reason="leak")
        second = choose(result, planner, CellConfig(), memory)
        assert second is not None
        assert np.linalg.norm(second.point - first.point) > memory.radius_m


def test_paper_writes_each_row_as_its_sets_finish(tmp_path, monkeypatch) -> None:
    # The sets themselves are the bench's (tested above); here a stand-in for one set checks that --paper
    # pools the sets of each (row, method) and rewrites the report whenever a row completes.
    import argparse

    import sim.bench
    from sim.commands import bench as command

    class FakeBench:
        taught = 7

        def __init__(self, cfg) -> None:
            pass

        def close(self) -> None:
            pass

    seen: list[tuple] = []
    cut_off = [True]

    def one_set(cfg, job):
        seen.append(job)
        if len(seen) == 20 and cut_off:  # stop part-way: the rows finished so far are in the report
            raise KeyboardInterrupt
        rec = {"attempts": 4, "successes": 3, "objects": 5, "removed": 3, "segmented": 8, "visible": 10,
               "labels_right": 2, "cycle_s": 40.0, "perception_ms": [100.0],
               "failures": {"friction": 1}}  # fmt: skip
        return rec, FakeBench.taught

    monkeypatch.setattr(sim.bench, "Bench", FakeBench)
    monkeypatch.setattr(command, "_worker_set", one_set)
    out = tmp_path / "paper.md"
    args = argparse.Namespace(
        seed=0, sets=3, max_attempts=None, oracle_masks=False, no_failure_memory=False, drop_jitter_m=0.0,
        jobs=1, out=str(out),
    )  # fmt: skip
    with pytest.raises(KeyboardInterrupt):
        command._paper(CellConfig(), args)
    text = out.read_text()
    # 19 sets finished: EASY's three methods (9 sets) and MEDIUM's three (9): pooled, pr 0.75 = 9 / 12.
    assert text.count("| 0.75 | 0.60 | 0.80 |") == 6
    assert "| HARD (paper 0.79 / 0.86 / 0.83) | seg2grasp | not run yet |" in text
    doc = json.loads(out.with_suffix(".json").read_text())
    assert len(doc) == 6 and doc["table|easy|None|yellow|seg2grasp"]["attempts"] == 12
    # A whole run: 8 rows x 3 methods x 3 seeds, each set once; the yellow bin at 0.5 m is the camera
    # study's first row, run once and reported in both studies.
    seen.clear()
    cut_off.clear()
    command._paper(CellConfig(), args)
    jobs = [job[:6] for job in seen]
    assert len(jobs) == 72 and len(set(jobs)) == 72
    text = out.read_text()
    assert "not run yet" not in text and "| yellow (the 50 cm row above) | seg2grasp | 0.75 |" in text
