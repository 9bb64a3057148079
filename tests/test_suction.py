"""The suction cups' seal tests on small MuJoCo scenes: Dex-Net 3.0's cases (flat, curved, edge, small object)
for the SPB1 30 spring model, against the rigid ring, and the datasheet's holding limits."""

from __future__ import annotations

import math

import sim  # noqa: F401 - the package loads triton before MuJoCo (sim/__init__.py)

# isort: split
import mujoco
import numpy as np
import pytest

from sim.suction import (
    SPB1_30,
    SPB1_40,
    SPRING_STRAIN,
    BreakRule,
    cup_seal,
    cup_spec,
    rigid_ring,
    spring_seal,
)


def scene(body: str) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """A fixed floor and one free body (MJCF geoms given), placed by its own pos."""
    xml = f"""<mujoco><worldbody><geom type="box" size="0.5 0.5 0.01" pos="0 0 -0.01"/>
    <body name="part">{"<freejoint/>"}{body}</body></worldbody></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    return m, d


UP = np.array([0.0, 0.0, 1.0])


def test_a_flat_face_seals_with_no_strain() -> None:
    m, d = scene('<geom type="box" size="0.05 0.04 0.025" pos="0 0 0.025"/>')
    res = spring_seal(m, d, [0.0, 0.0, 0.05], UP, SPB1_30)
    assert res.sealed and res.fit < 1e-3 and res.score > 0.99
    assert np.allclose(res.contact, [0.0, 0.0, 0.05], atol=1e-4)


def test_a_flat_face_seals_within_about_ten_degrees_of_the_cup_axis() -> None:
    m, d = scene('<geom type="box" size="0.08 0.08 0.025" pos="0 0 0.025"/>')
    for tilt, sealed in ((8.0, True), (20.0, False)):
        t = math.radians(tilt)
        res = spring_seal(m, d, [0.0, 0.0, 0.05], [math.sin(t), 0.0, math.cos(t)], SPB1_30)
        assert res.sealed is sealed, (tilt, res)
        if not sealed:
            assert res.reason == "poor_fit" and res.fit > SPRING_STRAIN


def test_curved_surfaces_seal_down_to_about_the_datasheets_minimum_radius() -> None:
    # A can lying on its side (the ring across its axis), radius 40 mm and 30 mm: the cone springs stretch
    # by a few per cent; at 20 mm (below the SPB1 30's 25 mm minimum convex radius) beyond 10 %.
    for radius, sealed in ((0.04, True), (0.03, True), (0.02, False)):
        m, d = scene(
            f'<geom type="cylinder" size="{radius} 0.06" pos="0 0 {radius}" quat="0.7071 0.7071 0 0"/>'
        )
        res = spring_seal(m, d, [0.0, 0.0, 2 * radius], UP, SPB1_30)
        assert res.sealed is sealed, (radius, res)
    # A ball's top: the ring conforms evenly.
    m, d = scene('<geom type="sphere" size="0.04" pos="0 0 0.04"/>')
    assert spring_seal(m, d, [0.0, 0.0, 0.08], UP, SPB1_30).sealed


def test_an_edge_leaks() -> None:
    m, d = scene('<geom type="box" size="0.05 0.04 0.025" pos="0 0 0.025"/>')
    res = spring_seal(m, d, [0.045, 0.0, 0.05], UP, SPB1_30)  # 5 mm from the edge: part of the ring is off it
    assert not res.sealed and res.reason == "leak"


def test_an_object_smaller_than_the_cup_leaks() -> None:
    m, d = scene('<geom type="box" size="0.01 0.01 0.01" pos="0 0 0.01"/>')  # 2 cm cube, cup 31 mm
    res = spring_seal(m, d, [0.0, 0.0, 0.02], UP, SPB1_30)
    assert not res.sealed and res.reason == "leak"


def test_a_second_part_under_the_ring_is_two_bodies_and_a_miss_is_no_object() -> None:
    xml = """<mujoco><worldbody><geom type="box" size="0.5 0.5 0.01" pos="0 0 -0.01"/>
    <body><freejoint/><geom type="box" size="0.05 0.04 0.025" pos="-0.05 0 0.025"/></body>
    <body><freejoint/><geom type="box" size="0.05 0.04 0.025" pos="0.05 0 0.025"/></body>
    </worldbody></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    assert spring_seal(m, d, [0.004, 0.0, 0.05], UP, SPB1_30).reason == "two_bodies"
    assert spring_seal(m, d, [0.3, 0.0, 0.0], UP, SPB1_30).reason == "no_object"  # the fixed floor


def test_a_bump_inside_the_ring_pokes_only_above_the_cone() -> None:
    # A 4 mm boss at the centre of a face fits under the bellows' cone (13 mm high there); the rigid ring
    # refuses anything above 5 mm. A boss near the lip (0.75 r) higher than the cone's face there pokes.
    body = (
        '<geom type="box" size="0.05 0.05 0.02" pos="0 0 0.02"/>'
        '<geom type="cylinder" size="0.003 {h}" pos="{x} 0 0.04"/>'
    )
    m, d = scene(body.format(h=0.004, x=0.0))
    assert spring_seal(m, d, [0.0, 0.0, 0.04], UP, SPB1_30).sealed
    m, d = scene(body.format(h=0.0035, x=0.0118))
    assert spring_seal(m, d, [0.0, 0.0, 0.04], UP, SPB1_30).reason == "poke"
    assert cup_seal(m, d, [0.0, 0.0, 0.04], UP, rigid_ring(0.015)).sealed  # the ring's 5 mm rule lets it in


def test_the_holding_limits_follow_the_datasheet() -> None:
    rule = BreakRule(SPB1_30, 60.0)
    assert rule.vacuum_force == pytest.approx(20.7, abs=0.01)  # the SPB1 30's suction force at -60 kPa
    assert rule.mu == pytest.approx(15.5 / 20.7)
    g = 9.81
    assert rule.violated(np.array([0, 0, -2.0 * g, 0, 0, 0])) is None  # 2 kg, centred
    assert rule.violated(np.array([0, 0, -2.2 * g, 0, 0, 0])) == "vacuum"
    # The linearised friction limit: sqrt3 |f_x| <= mu (f_z + V): a lateral pull below that holds.
    lateral = rule.mu * rule.vacuum_force / math.sqrt(3.0)
    assert rule.violated(np.array([0.95 * lateral, 0, 0, 0, 0, 0])) is None
    assert rule.violated(np.array([1.05 * lateral, 0, 0, 0, 0, 0])) == "friction"
    assert rule.violated(np.array([0, 0, 0, 1.05 * rule.bending_limit, 0, 0])) == "bending"
    assert BreakRule(SPB1_30, 30.0).vacuum_force == pytest.approx(rule.vacuum_force / 2)
    # A heavy part on a tilted face: 0.9 kg holds at 15 deg and slips at 35 deg (50 kPa).
    at50 = BreakRule(SPB1_30, 50.0)
    for tilt, reason in ((15.0, None), (35.0, "friction")):
        t = math.radians(tilt)
        w = np.array([0.9 * g * math.sin(t), 0, -0.9 * g * math.cos(t), 0, 0, 0])
        assert at50.violated(w) == reason, tilt


def test_the_spb1_40_holds_its_datasheets_force_and_needs_a_larger_face() -> None:
    rule = BreakRule(SPB1_40, 60.0)
    assert rule.vacuum_force == pytest.approx(35.9, abs=0.01)  # the SPB1 40's suction force at -60 kPa
    assert rule.mu == pytest.approx(24.8 / 35.9)
    # A 0.9 kg part pulled with a 0.15 N m twist: the SPB1 30 lets it turn off, the SPB1 40 holds it.
    w = np.array([0, 0, -0.9 * 9.81, 0, 0, 0.15])
    assert BreakRule(SPB1_30, 78.0).violated(w) == "torsion"
    assert BreakRule(SPB1_40, 78.0).violated(w) is None
    # A 4 x 4 cm face seals under the 31 mm cup and leaks under the 41 mm one.
    m, d = scene('<geom type="box" size="0.02 0.02 0.025" pos="0 0 0.025"/>')
    assert spring_seal(m, d, [0.0, 0.0, 0.05], UP, SPB1_30).sealed
    res = spring_seal(m, d, [0.0, 0.0, 0.05], UP, SPB1_40)
    assert not res.sealed and res.reason == "leak"
    assert cup_spec("spb1-40", 0.015) is SPB1_40
