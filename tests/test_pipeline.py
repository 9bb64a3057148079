"""The whole pipeline: target rules, given masks, re-ranking, regrasp, labels from the parallel
classifier, camera-frame results, stage timings."""

from __future__ import annotations

import dataclasses
import threading

import numpy as np
import pytest
from perception_helpers import box, config, lying_cylinder, ranked, scene, sphere, standing_cylinder

from core.config import CellConfig, GraspConfig
from core.errors import FrameError
from pipeline.classify.exemplar import ExemplarClassifier
from pipeline.ranking import rank
from pipeline.result import Weights
from pipeline.run import Pipeline

STAGES = {"segmentation", "filtering", "grasping", "classification", "total"}


@pytest.fixture(scope="module")
def bin_frame():
    # Four objects (ids 1..4: box, standing cylinder, lying can, ball); the standing cylinder, 12 cm, is
    # the tallest.
    return scene(
        box(-0.15, 0.08, 0.08, 0.06, 0.05),
        standing_cylinder(0.17, -0.09, 0.035, 0.12),
        lying_cylinder(0.0, -0.05, 0.035, 0.14),
        sphere(-0.12, -0.08, 0.045),
        small=False,
    )


def gt_id_of(frame, result, object_id: int) -> int:
    """The ground-truth object most of a predicted mask covers."""
    ids, counts = np.unique(frame.gt_masks[result.object(object_id).mask], return_counts=True)
    return int(ids[np.argmax(counts)])


def test_target_is_the_tallest_object_with_segmentation(bin_frame):
    with Pipeline(config()) as p:
        ranking = ranked(p, bin_frame)
    result = ranking.result
    assert len(result.objects) == 4
    assert ranking.target is not None
    assert gt_id_of(bin_frame, result, ranking.target) == 2  # the 12 cm standing cylinder
    assert result.object(ranking.target).centroid[2] == pytest.approx(0.12, abs=0.004)
    assert set(result.timings_ms) == STAGES
    assert all(v >= 0 for v in result.timings_ms.values())
    assert result.timings_ms["total"] >= result.timings_ms["segmentation"] + result.timings_ms["filtering"]
    # Every object with a suction point has a unit normal toward the camera (up, here).
    for o in ranking.objects:
        if o.best is not None:
            n = o.candidates.normals[o.best]
            assert abs(np.linalg.norm(n) - 1) < 1e-4 and n[2] > 0.5
    assert result.masks is not None and result.masks.shape == bin_frame.shape
    assert result.points is not None and result.normals is not None


def test_nearest_rule_picks_the_object_nearest_the_camera():
    # A tall box at the bin's corner (top 0.10 m, 0.43 m from the camera) and a lower one right under
    # the camera (top 0.08 m, 0.42 m away): "highest" picks the first, "nearest" the second.
    frame = scene(box(0.22, 0.13, 0.06, 0.06, 0.10), box(0.0, 0.0, 0.06, 0.06, 0.08))
    cfg = config()
    with Pipeline(cfg) as p:
        assert ranked(p, frame, frame.gt_masks).target == 1
    cfg.filtering.target_rule = "nearest"
    with Pipeline(cfg) as p:
        ranking = ranked(p, frame, frame.gt_masks)
    assert ranking.target == 2 and ranking.result.target_rule == "nearest"


def test_given_masks_keep_their_ids_and_are_checked():
    frame = scene(box(-0.1, 0.0, 0.06, 0.06, 0.04), box(0.1, 0.0, 0.06, 0.06, 0.07))
    masks = np.zeros(frame.shape, np.uint16)
    masks[frame.gt_masks == 1] = 42
    masks[frame.gt_masks == 2] = 5
    with Pipeline(config()) as p:
        ranking = ranked(p, frame, masks)
        assert sorted(o.id for o in ranking.objects) == [5, 42]
        assert ranking.target == 5
        np.testing.assert_array_equal(ranking.result.masks, masks)
        with pytest.raises(FrameError, match="masks are 3x2 but the frame is 320x288"):
            p.run(frame, np.zeros((2, 3), np.uint16))


def test_mask_without_depth_is_rejected_readably():
    frame = scene(box(0.0, 0.0, 0.06, 0.06, 0.04))
    masks = frame.gt_masks.copy()
    frame.depth[:40, :40] = 0.0
    masks[:40, :40] = 9
    with Pipeline(config()) as p:
        result = ranked(p, frame, masks)
    assert result.object(9).rejected == "fewer than 3 depth readings on the mask"
    assert result.object(9).best is None and result.target == 1


def test_rerank_moves_the_best_candidate_and_keeps_candidates(bin_frame):
    with Pipeline(config()) as p:
        result = p.run(bin_frame, bin_frame.gt_masks)
    before = rank(result, Weights()).object(3)
    terms = before.candidates.terms.copy()
    ok = before.candidates.reason == 0
    can = rank(result, Weights.normalised(0, 0, 1)).object(3)
    assert can.candidates.terms[can.best, 2] == pytest.approx(terms[ok, 2].max())
    can = rank(result, Weights.normalised(0, 1, 0)).object(3)
    assert can.candidates.terms[can.best, 1] == pytest.approx(terms[ok, 1].max())
    np.testing.assert_array_equal(result.object(3).candidates.terms, terms)  # nothing recomputed
    assert rank(result, Weights.normalised(0.5, 0.2, 0.3)).object(3).best == before.best
    assert before.best is not None  # an older ranking is not changed by a newer one


def test_a_ranking_is_a_new_view_and_the_result_stays_unchanged(bin_frame):
    """A reader holding an old ranking (a published snapshot) while the weights change sees a consistent
    view: its weights, best candidates and target belong together and stay as they were."""
    with Pipeline(config()) as p:
        result = p.run(bin_frame, bin_frame.gt_masks)
    old = rank(result, Weights.normalised(1, 0, 0))
    old_best = {o.id: o.best for o in old.objects}
    new = rank(result, Weights.normalised(0, 1, 0))
    assert any(new.object(i).best != b for i, b in old_best.items())  # the weights do move something
    assert {o.id: o.best for o in old.objects} == old_best and old.weights == Weights(1.0, 0.0, 0.0)
    for o in old.objects:
        if o.best is not None:
            scores = o.candidates.scores(old.weights, o.reason)
            assert o.best == int(np.argmax(scores))  # consistent with its own weights
    with pytest.raises(ValueError):
        result.object(3).candidates.terms[0, 0] = 0.0  # perception's arrays are read-only
    with pytest.raises(ValueError):
        old.object(3).reason[0] = 1


def test_regrasp_recomputes_only_grasping(bin_frame):
    with Pipeline(config()) as p:
        result = p.run(bin_frame, bin_frame.gt_masks)
        strict = GraspConfig(psi=37, phi_deg=10.0)
        again = p.regrasp(bin_frame, result, strict)
    valid_before = sum(int((o.candidates.reason == 0).sum()) for o in result.objects)
    valid_after = sum(int((o.candidates.reason == 0).sum()) for o in again.objects)
    assert valid_after < valid_before
    assert (
        rank(again, Weights()).object(4).best is None
    )  # a ball cannot hold a cup, all samples within 10 deg
    assert again.points is result.points and again.normals is result.normals  # cached, not recomputed
    for a, b in zip(result.objects, again.objects, strict=True):
        np.testing.assert_array_equal(a.centroid, b.centroid)
        assert a.plane_area_m2 == b.plane_area_m2
    assert again.timings_ms["grasping"] > 0
    assert again.timings_ms["segmentation"] == result.timings_ms["segmentation"]


class RecordingExemplar(ExemplarClassifier):
    """The real exemplar classifier, noting which threads classify."""

    threads: set[str]

    def classify(self, frame, masks, points):
        self.threads.add(threading.current_thread().name)
        return super().classify(frame, masks, points)


def test_labels_come_from_the_classifier_pool(bin_frame, tmp_path):
    cfg = CellConfig()
    clf = RecordingExemplar(cfg.classification, cfg.vocabulary.categories, tmp_path / "exemplars.json")
    clf.threads = set()
    with Pipeline(cfg, classifier=clf) as p:
        first = p.run(bin_frame, bin_frame.gt_masks)
        assert all(o.label == "unknown" for o in first.objects)  # nothing taught yet
        pts = first.points
        clf.teach(bin_frame, first.object(1).mask, pts, "box")
        clf.teach(bin_frame, first.object(4).mask, pts, "ball")
        result = p.run(bin_frame, bin_frame.gt_masks)
    assert result.object(1).label == "box" and result.object(4).label == "ball"
    assert result.object(1).label_confidence > 0.5
    assert result.object(1).top_k[0][0] == "box"
    assert clf.threads and all(name.startswith("classify") for name in clf.threads)
    assert threading.current_thread().name not in clf.threads


def test_without_a_pose_results_are_in_the_camera_frame():
    frame = scene(box(-0.1, 0.0, 0.06, 0.06, 0.04), box(0.1, 0.05, 0.06, 0.06, 0.09))
    frame.T_world_camera = None
    with Pipeline(config()) as p:
        result = ranked(p, frame, frame.gt_masks)
    assert result.coordinates == "camera"
    np.testing.assert_array_equal(result.result.up, [0.0, 0.0, -1.0])
    assert result.target == 2  # "highest" = nearest along the camera's -z
    tall = result.object(2)
    assert tall.centroid[2] == pytest.approx(0.5 - 0.09, abs=0.004)  # depth of its top face
    assert tall.candidates.normals[tall.best][2] < -0.99  # toward the camera
    assert result.to_json()["coordinates"] == "camera"


def test_regrasp_from_the_result_arrays_alone_matches(bin_frame):
    # A result without its cached GraspScene (e.g. rebuilt from a recording) regrasps from its
    # world-frame cloud and normals: the same candidates.
    with Pipeline(config()) as p:
        result = p.run(bin_frame, bin_frame.gt_masks)
        cfg = GraspConfig(cup_radius_m=0.02)
        cached = p.regrasp(bin_frame, result, cfg)
        rebuilt = p.regrasp(bin_frame, dataclasses.replace(result, grasp_scene=None), cfg)
    for a, b in zip(cached.objects, rebuilt.objects, strict=True):
        np.testing.assert_array_equal(a.candidates.reason, b.candidates.reason)
        np.testing.assert_allclose(a.candidates.terms, b.candidates.terms, atol=1e-4)
    assert rank(cached, Weights()).target == rank(rebuilt, Weights()).target


def test_tilted_camera_gives_the_same_world_answer():
    # The same box seen from a camera tilted 25 degrees (a rotation that is not its own inverse): the
    # suction point, its normal and Alg. 1's centroid agree in the world frame.
    from perception_helpers import SMALL

    from pipeline.synthetic import look_down_pose, render

    objects = [box(0.03, -0.02, 0.10, 0.08, 0.05)]
    answers = []
    for tilt in (0.0, 25.0):
        frame = render(objects, SMALL, look_down_pose(0.5, tilt_deg=tilt), seed=3)
        assert not np.allclose(frame.T_world_camera[:3, :3], frame.T_world_camera[:3, :3].T) or tilt == 0
        with Pipeline(config()) as p:
            o = ranked(p, frame, frame.gt_masks).object(1)
        assert o.best is not None
        answers.append((o.candidates.points[o.best], o.candidates.normals[o.best], o.centroid))
    (p0, n0, c0), (p1, n1, c1) = answers
    assert n1[2] > np.cos(np.radians(3)) and n0[2] > np.cos(np.radians(3))
    assert abs(p1[2] - 0.05) < 0.003 and np.linalg.norm(p1[:2] - p0[:2]) < 0.012
    assert np.linalg.norm(c1 - c0) < 0.006


def test_nan_and_inf_depth_are_masked_everywhere():
    # Frames built in memory (the simulator's) may carry NaN or inf where there is no reading.
    frame = scene(box(0.0, 0.0, 0.06, 0.06, 0.05), box(0.1, 0.05, 0.05, 0.05, 0.08))
    frame.depth[100:110, 100:200] = np.nan
    frame.depth[:5] = np.inf
    with Pipeline(config()) as p:
        ranking = ranked(p, frame)
    result = ranking.result
    assert len(result.objects) == 2 and all(o.best is not None for o in ranking.objects)
    assert gt_id_of(frame, result, ranking.target) == 2
    assert np.isfinite(result.points).all() and np.isfinite(result.normals).all()
    assert not result.normal_ok[100:110, 100:200].any() and not result.workspace_mask[:5].any()


def test_a_dark_box_without_most_readings_is_found_once_its_holes_are_filled(bin_frame):
    # A dark part on a ToF camera: 70 % of the box's pixels (id 1, 8 x 6 cm, 5 cm tall) lose their reading.
    rng = np.random.default_rng(3)
    depth = bin_frame.depth.copy()
    depth[(bin_frame.gt_masks == 1) & (rng.random(depth.shape) < 0.7)] = 0.0
    dark = dataclasses.replace(bin_frame, depth=depth)

    def box_target(cfg: CellConfig):
        with Pipeline(cfg) as p:
            result = p.run(dark)
        hits = [o for o in result.objects if gt_id_of(dark, result, o.id) == 1]
        return hits[0] if hits else None, result

    found, _ = box_target(config())
    assert found is None or (found.candidates.reason == 0).sum() == 0  # lost: no mask or no suction point
    cfg = config()
    cfg.camera.fill_holes_px = 7
    found, result = box_target(cfg)
    assert found is not None and (found.candidates.reason == 0).sum() > 10
    assert found.centroid[2] == pytest.approx(0.05, abs=0.004)
    assert dark.depth is depth and (dark.depth == 0).sum() == (depth == 0).sum()  # the frame is not changed
    assert len(result.objects) == 4
