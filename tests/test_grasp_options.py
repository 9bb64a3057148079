"""Options beyond the paper's Alg. 1 and 2: suction points on smoothly curved surfaces
(`grasp.curved_support`), and the occlusion of a mask's border with the "highest-free" target rule."""

from __future__ import annotations

import numpy as np
import pytest
from perception_helpers import box, config, ranked, scene, sphere

from pipeline.filtering import occluded_fractions
from pipeline.ranking import RankedObject, choose_target
from pipeline.result import Candidates, ObjectResult
from pipeline.run import Pipeline


def run(frame, **grasp):
    with Pipeline(config(**grasp)) as p:
        return ranked(p, frame, frame.gt_masks)


@pytest.fixture(scope="module")
def small_ball():
    return scene(sphere(0.0, 0.0, 0.03), small=False)


def test_a_small_ball_gets_no_point_from_the_plain_test(small_ball):
    o = run(small_ball, curved_support=False).object(1)
    assert o.best is None and "cup_off_surface" in (o.rejected or "")


def test_a_small_ball_gets_a_suction_point_at_its_apex_with_curved_support(small_ball):
    o = run(small_ball, curved_support=True).object(1)
    assert o.best is not None
    p, n = o.candidates.points[o.best], o.candidates.normals[o.best]
    assert np.linalg.norm(p[:2]) < 0.008  # within 8 mm of the apex (0, 0, 0.06)
    assert p[2] == pytest.approx(0.06, abs=0.003)
    assert n[2] > np.cos(np.radians(8))


def test_curved_support_does_not_bridge_a_box_edge():
    # A 20 x 20 mm top face stays too small for the 15 mm cup: the side faces are a crease, not a curve.
    frame = scene(box(0.0, 0.0, 0.02, 0.02, 0.06), small=False)
    o = run(frame, curved_support=True).object(1)
    assert o.best is None and "cup_off_surface" in (o.rejected or "")


def test_a_board_under_a_block_is_occluded_and_the_free_rule_avoids_it():
    # Id 1: a 2 cm board; id 2: a block lying on its left end; id 3: a free box 3 cm tall.
    frame = scene(
        box(-0.08, 0.0, 0.20, 0.12, 0.02),
        box(-0.13, 0.0, 0.06, 0.06, 0.04, z0=0.02),
        box(0.15, 0.05, 0.08, 0.08, 0.03),
        small=False,
    )
    ranking = run(frame)
    result = ranking.result
    assert result.points is not None
    occ = occluded_fractions(result.masks, result.points[..., 2], np.any(result.points != 0, axis=-1))
    assert occ[1] > 0.1
    assert occ[2] < 0.05 and occ[3] < 0.05
    assert result.object(1).occluded == pytest.approx(occ[1])


def _obj(i: int, z: float, occluded: float, tilt_deg: float = 0.0) -> RankedObject:
    """A pickable object (one valid candidate, its normal `tilt_deg` from up) whose plane centroid is at
    height z."""
    t = np.radians(tilt_deg)
    c = Candidates(
        np.zeros((1, 3), np.float32),
        np.array([[np.sin(t), 0.0, np.cos(t)]], np.float32),
        np.zeros((1, 2), np.int32),
        np.zeros((1, 3), np.float32),
        np.zeros(1, np.int8),
    )
    centroid, normal = np.array([0.0, 0.0, z]), np.array([0.0, 0.0, 1.0])
    o = ObjectResult(i, np.zeros((2, 2), bool), centroid, normal, 0.01, c, occluded=occluded)
    return RankedObject(o, np.zeros(1, np.int8), 0, None)


def test_highest_free_rule_prefers_the_highest_unoccluded_object():
    objects = (_obj(1, 0.12, 0.4), _obj(2, 0.08, 0.0), _obj(3, 0.05, 0.0))
    up, cam = np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 0.5])
    assert choose_target(objects, "highest", cam, up) == 1
    assert choose_target(objects, "highest-free", cam, up) == 2
    covered = tuple(_obj(o.id, float(o.centroid[2]), 0.5) for o in objects)
    assert choose_target(covered, "highest-free", cam, up) == 1  # none free: the highest


def test_hold_tilt_prefers_objects_offering_a_level_face():
    objects = (_obj(1, 0.12, 0.0, tilt_deg=34.0), _obj(2, 0.08, 0.0, tilt_deg=12.0), _obj(3, 0.05, 0.0))
    up, cam = np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 0.5])
    assert choose_target(objects, "highest", cam, up) == 1  # off: the paper's rule
    assert choose_target(objects, "highest", cam, up, hold_tilt_deg=20.0) == 2
    assert choose_target(objects, "highest", cam, up, hold_tilt_deg=5.0) == 3
    steep = (_obj(1, 0.12, 0.0, tilt_deg=34.0), _obj(2, 0.08, 0.0, tilt_deg=30.0))
    assert choose_target(steep, "highest", cam, up, hold_tilt_deg=20.0) == 1  # none level: all of them
