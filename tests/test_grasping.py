"""Suction grasping (Alg. 2 and Eq. 2) on analytic scenes with ground-truth masks."""

from __future__ import annotations

import math

import numpy as np
import pytest
from perception_helpers import box, config, lying_cylinder, ranked, scene, tilted_box

from core.config import GraspConfig
from pipeline.ranking import rank
from pipeline.result import REASONS, Weights
from pipeline.run import Pipeline


@pytest.fixture(scope="module")
def pipeline():
    with Pipeline(config()) as p:
        yield p


def reason_counts(o) -> dict[str, int]:
    codes, counts = np.unique(o.reason, return_counts=True)
    return {REASONS[int(c)]: int(n) for c, n in zip(codes, counts, strict=True)}


def test_box_top_face_centre_and_normal(pipeline):
    # A 10 x 8 x 5 cm box, yawed 20 degrees, centred at (0.05, -0.03).
    frame = scene(box(0.05, -0.03, 0.10, 0.08, 0.05, yaw=math.radians(20)))
    result = ranked(pipeline, frame, frame.gt_masks)
    o = result.object(1)
    assert o is not None and o.best is not None and o.rejected is None
    point = o.candidates.points[o.best]
    normal = o.candidates.normals[o.best]
    assert abs(point[2] - 0.05) < 0.003  # on the top face
    assert np.hypot(point[0] - 0.05, point[1] + 0.03) < 0.012  # near its centre
    assert math.degrees(math.acos(min(1.0, float(normal[2])))) < 3.0  # the face normal, +z
    assert abs(np.linalg.norm(normal) - 1) < 1e-4
    # Alg. 1 on the same object: the plane's centroid on the top face, its area the face's 80 cm^2.
    assert abs(o.centroid[2] - 0.05) < 0.003
    assert o.object.plane_area_m2 == pytest.approx(0.10 * 0.08, rel=0.15)
    assert result.coordinates == "world" and result.target == 1


def test_tilted_face_normal(pipeline):
    frame = scene(tilted_box(0.0, 0.02, 0.12, 0.10, 0.03, tilt_deg=25, z=0.08))
    o = ranked(pipeline, frame, frame.gt_masks).object(1)
    assert o is not None and o.best is not None
    expected = np.array([0.0, -math.sin(math.radians(25)), math.cos(math.radians(25))])
    angle = math.degrees(math.acos(float(np.clip(o.candidates.normals[o.best] @ expected, -1, 1))))
    assert angle < 3.0
    s_theta = o.candidates.terms[o.best, 0]
    assert s_theta == pytest.approx(1 - 25 / (90 - 40), abs=0.06)  # S_theta = 1 - theta / (90 - delta)


def test_lying_cylinder_top_ridge(pipeline):
    # A can of radius 4 cm lying along a direction of yaw 30 degrees: its ridge is the line z = 0.08.
    yaw = math.radians(30)
    frame = scene(lying_cylinder(-0.04, 0.03, 0.04, 0.16, yaw=yaw))
    o = ranked(pipeline, frame, frame.gt_masks).object(1)
    assert o is not None and o.best is not None
    p = o.candidates.points[o.best]
    axis = np.array([math.cos(yaw), math.sin(yaw)])
    rel = p[:2] - np.array([-0.04, 0.03])
    off_axis = abs(float(axis[0] * rel[1] - axis[1] * rel[0]))
    assert off_axis < 0.006  # across the ridge: within 6 mm of the axis line
    assert abs(p[2] - 0.08) < 0.003
    assert o.candidates.normals[o.best][2] > math.cos(math.radians(8))


def test_moving_a_weight_changes_the_ranking(pipeline):
    # One object made of two boxes (given as one mask): a large face tilted 30 degrees and a small
    # level step. The distance term prefers the large face (Alg. 1's plane and centroid are there);
    # the angle term prefers the level face.
    frame = scene(
        tilted_box(0.0, 0.05, 0.12, 0.12, 0.03, tilt_deg=30, z=0.06),
        box(0.0, -0.06, 0.06, 0.06, 0.05),
    )
    masks = np.where(frame.gt_masks > 0, 7, 0).astype(np.uint16)
    result = pipeline.run(frame, masks)
    cand = result.object(7).candidates
    valid = cand.reason == 0
    on_level = valid & (cand.points[:, 1] < -0.02)
    on_tilted = valid & (cand.points[:, 1] > 0.0)
    assert on_level.sum() > 5 and on_tilted.sum() > 5

    o = rank(result, Weights.normalised(1, 0, 0)).object(7)
    assert cand.points[o.best][1] < -0.02  # the level face
    assert cand.terms[o.best, 0] == pytest.approx(cand.terms[valid, 0].max())
    ranking = rank(result, Weights.normalised(0, 1, 0))
    o = ranking.object(7)
    assert cand.points[o.best][1] > 0.0  # the tilted face, near C_T
    assert cand.terms[o.best, 1] == pytest.approx(cand.terms[valid, 1].max())
    # The JSON follows the ranking: its score is the new weighted sum.
    doc = ranking.to_json()["objects"][0]["suction"]
    assert doc["score"] == pytest.approx(doc["terms"]["S_d"], abs=1e-4)


def test_small_face_rejected_cup_off_surface(pipeline):
    # A 2 x 2 cm face cannot hold a cup of radius 15 mm; a 4 x 4 cm face can (full resolution: the
    # normals' invalid band along a depth edge is 4 pixels, 8 mm at half resolution).
    frame = scene(box(-0.08, 0.0, 0.02, 0.02, 0.06), box(0.08, 0.0, 0.04, 0.04, 0.06), small=False)
    result = ranked(pipeline, frame, frame.gt_masks)
    small, large = result.object(1), result.object(2)
    assert small.best is None
    assert small.rejected.startswith("no candidate: ")
    assert "cup_off_surface" in small.rejected
    assert reason_counts(small).get("cup_off_surface", 0) > 0
    assert large.best is not None and large.rejected is None
    assert result.target == 2


def test_near_wall_rejected(pipeline):
    # A box pressed against the +x side of the workspace (x max 0.29): candidates whose cup disc would
    # cross x = 0.29 - 0.005 are near_wall; those further in are valid.
    frame = scene(box(0.255, 0.0, 0.07, 0.06, 0.04))
    o = ranked(pipeline, frame, frame.gt_masks).object(1)
    cand = o.candidates
    wall = cand.reason == REASONS.index("near_wall")
    assert wall.any()
    r = 0.015
    assert np.all(cand.points[wall, 0] + r * 0.999 > 0.285 - 0.004)
    assert o.best is not None and cand.points[o.best, 0] + r <= 0.285 + 1e-6


def test_object_across_the_wall_gets_a_readable_reason(pipeline):
    # A box reaching past the workspace's side (x max 0.29): every candidate is rejected, and the object's
    # reason lists each rejection with its count, most frequent first.
    frame = scene(box(0.28, 0.0, 0.05, 0.06, 0.04))
    o = ranked(pipeline, frame, frame.gt_masks).object(1)
    assert o.best is None
    assert o.rejected.startswith("no candidate: ")
    listed = {}
    for part in o.rejected.removeprefix("no candidate: ").split(", "):
        name, count = part.rsplit(" (", 1)
        listed[name] = int(count.rstrip(")"))
    assert listed == {k: v for k, v in reason_counts(o).items() if k}
    assert list(listed.values()) == sorted(listed.values(), reverse=True)
    assert "near_wall" in listed


def test_steep_face_is_too_steep(pipeline):
    frame = scene(tilted_box(0.0, 0.0, 0.12, 0.10, 0.03, tilt_deg=60, z=0.08))
    o = ranked(pipeline, frame, frame.gt_masks).object(1)
    assert o.best is None
    assert "too_steep" in o.rejected


def test_regrasp_with_a_bigger_cup(pipeline):
    # The 5 x 5 cm face holds a 15 mm cup but not a 25 mm one; regrasp does not touch the original.
    frame = scene(box(0.0, 0.0, 0.05, 0.05, 0.06), box(0.12, 0.05, 0.10, 0.10, 0.03))
    result = pipeline.run(frame, frame.gt_masks)
    assert rank(result, Weights()).object(1).best is not None
    big = GraspConfig(cup_radius_m=0.025)
    again = rank(pipeline.regrasp(frame, result, big), Weights())
    assert again.object(1).best is None and "cup_off_surface" in again.object(1).rejected
    assert again.object(2).best is not None
    before = rank(result, Weights())
    assert before.object(1).best is not None  # unchanged
    assert again.target == 2 and before.target == 1
    assert again.object(1).label == before.object(1).label
    np.testing.assert_array_equal(again.object(1).centroid, before.object(1).centroid)


def test_point_above_the_workspace_is_outside_workspace(pipeline):
    # The workspace ends 0.30 m above the floor: a 0.32 m tall box's top face is outside it.
    frame = scene(box(0.0, 0.0, 0.08, 0.08, 0.32), box(0.15, 0.08, 0.08, 0.08, 0.05))
    result = ranked(pipeline, frame, frame.gt_masks)
    tall = result.object(1)
    assert tall.best is None and "outside_workspace" in tall.rejected
    assert result.target == 2
