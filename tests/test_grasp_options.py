"""Options beyond the paper's Alg. 1 and 2: suction points on smoothly curved surfaces
(`grasp.curved_support`), and the occlusion of a mask's border with the "highest-free" target rule."""

from __future__ import annotations

import math

import numpy as np
import pytest
from perception_helpers import box, config, ranked, scene, sphere

from pipeline.filtering import occluded_fractions, overhangs
from pipeline.ranking import RankedObject, choose_target, rank
from pipeline.result import REASONS, Candidates, ObjectResult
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


@pytest.fixture(scope="module")
def board_under_block():
    # Id 1: a 2 cm board; id 2: a block lying on its left end (top 6 cm); id 3: a free box 3 cm tall.
    return scene(
        box(-0.08, 0.0, 0.20, 0.12, 0.02),
        box(-0.13, 0.0, 0.06, 0.06, 0.04, z0=0.02),
        box(0.15, 0.05, 0.08, 0.08, 0.03),
        small=False,
    )


def test_a_board_under_a_block_is_occluded_and_the_free_rule_avoids_it(board_under_block):
    ranking = run(board_under_block)
    result = ranking.result
    assert result.points is not None
    occ = occluded_fractions(result.masks, result.points[..., 2], np.any(result.points != 0, axis=-1))
    assert occ[1] > 0.1
    assert occ[2] < 0.05 and occ[3] < 0.05
    assert result.object(1).occluded == pytest.approx(occ[1])


def _obj(i: int, z: float, occluded: float, tilt_deg: float = 0.0, overhang: float = 0.0) -> RankedObject:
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
    o = ObjectResult(
        i, np.zeros((2, 2), bool), centroid, normal, 0.01, c, occluded=occluded, overhang=overhang
    )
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


def test_max_com_offset_keeps_only_points_near_the_centroid():
    # A 20 x 12 cm box, its centroid at (0.03, -0.02): with the limit, every valid candidate lies within
    # 2 cm of the centroid horizontally and those beyond are `off_centre`; without it, points up to the
    # box's far corners are valid (the paper).
    frame = scene(box(0.03, -0.02, 0.20, 0.12, 0.05))
    free = run(frame).object(1)
    held = run(frame, max_com_offset_m=0.02).object(1)
    off = REASONS.index("off_centre")

    def lever(o, which):
        pts = o.candidates.points[which]
        return np.hypot(pts[:, 0] - o.centroid[0], pts[:, 1] - o.centroid[1])

    assert not (free.reason == off).any()
    assert lever(free, free.reason == 0).max() > 0.05
    valid = held.reason == 0
    assert valid.any() and held.best is not None
    assert lever(held, valid).max() <= 0.02 + 1e-6
    assert (held.reason == off).sum() > valid.sum()
    assert lever(held, held.reason == off).min() > 0.02 - 1e-6


def test_max_com_offset_leaves_an_object_without_a_near_point_unpicked():
    # A 16 cm ring-like part: two boxes whose centroid falls in the gap between them (no point within 1 cm
    # of it). The object offers no suction point and says why.
    frame = scene(box(-0.05, 0.0, 0.06, 0.06, 0.05), box(0.05, 0.0, 0.06, 0.06, 0.05))
    masks = frame.gt_masks.copy()
    masks[masks == 2] = 1  # one object of two parts
    with Pipeline(config(max_com_offset_m=0.01)) as p:
        o = ranked(p, frame, masks).object(1)
    assert o.best is None and "off_centre" in (o.rejected or "")


def test_wall_clearance_prefers_a_part_away_from_the_bin_wall():
    # The higher box lies against the workspace's +x side (x max 0.29); a lower one is in the middle.
    frame = scene(box(0.25, 0.0, 0.08, 0.06, 0.06), box(-0.08, 0.0, 0.08, 0.06, 0.04))
    paper = run(frame)
    assert paper.target == 1  # the highest, against the wall
    assert paper.object(1).object.wall_gap_m == math.inf  # not computed with the preference off
    with Pipeline(config()) as p:
        p.cfg.filtering.wall_clearance_m = 0.02
        clear = ranked(p, frame, frame.gt_masks)
    assert clear.object(1).object.wall_gap_m < 0.01
    # The middle box spans y -0.03..0.03 and x -0.12..-0.04: 0.16 m from the y sides (+-0.19).
    assert clear.object(2).object.wall_gap_m == pytest.approx(0.16, abs=0.005)
    assert clear.target == 2
    # Only a preference: with the middle box skipped, the part against the wall is still the target.
    assert rank(clear.result, clear.weights, skipped={2}).target == 1


def test_overhang_finds_a_neighbour_standing_over_a_lower_part(board_under_block):
    frame = board_under_block
    paper = run(frame)
    assert all(o.object.overhang == 0.0 for o in paper.objects)  # not computed with the preference off
    with Pipeline(config()) as p:
        p.cfg.filtering.max_overhang = 0.1
        result = ranked(p, frame, frame.gt_masks).result
    # The block's border makes up about a quarter of the band around the board; nothing stands over the
    # block or the free box.
    assert 0.15 < result.object(1).overhang < 0.4
    assert result.object(2).overhang == 0.0 and result.object(3).overhang == 0.0
    assert result.points is not None
    valid = np.any(result.points != 0, axis=-1)
    depth = 0.5 - result.points[..., 2]  # the helper's camera looks straight down from 0.5 m
    found = overhangs(result.masks, result.points[..., 2], valid, depth, frame.intrinsics.fx)
    assert found[1] == pytest.approx(result.object(1).overhang, abs=0.02)


def test_max_overhang_prefers_parts_nothing_stands_over():
    objects = (_obj(1, 0.12, 0.0, overhang=0.3), _obj(2, 0.08, 0.0, overhang=0.05), _obj(3, 0.05, 0.0))
    up, cam = np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 0.5])
    assert choose_target(objects, "highest", cam, up) == 1  # off: the paper's rule
    assert choose_target(objects, "highest", cam, up, max_overhang=0.1) == 2
    assert choose_target(objects, "highest", cam, up, max_overhang=0.0) == 3
    covered = (_obj(1, 0.12, 0.0, overhang=0.3), _obj(2, 0.08, 0.0, overhang=0.5))
    assert choose_target(covered, "highest", cam, up, max_overhang=0.1) == 1  # none open: all of them
