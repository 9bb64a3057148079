"""GUI logic of the dashboard, driven by setting viser handle values from Python (no browser).

Setting `handle.value` runs the handle's callbacks in this thread with `event.client is None`, exactly
the code a browser's change runs on viser's thread pool; the panel then hands the change to the
controller thread. A real dashboard on the simulated cell (no HTTP server started).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from dashboard_helpers import make_server, teach_ground_truth, wait_for

from app.auth import Principal
from app.control import commands as cmds
from app.gui import Panel

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    s = make_server(tmp_path_factory.mktemp("gui"), start=False)
    teach_ground_truth(s)
    yield s
    s.close()


def panel(server, role: str) -> Panel:
    return server.dashboard.add_panel(Principal(f"a-{role}", role), server.dashboard.server.gui)


def best_points(server) -> dict[int, tuple]:
    snap = server.controller.snapshot()
    return {
        o.id: tuple(np.round(o.candidates.points[o.best], 5))
        for o in snap.ranking.objects
        if o.best is not None
    }


def test_weight_slider_reranks_the_frozen_frame_and_stays_normalised(server):
    p = panel(server, "integrator")
    frame_before = server.controller.frame_id
    p.tune.w_theta.value = 1.0  # all weight on S_theta
    assert p.last_reply is not None and p.last_reply.code == 200, p.last_reply
    w = server.controller.tuning.weights
    assert w.w_theta == pytest.approx(1.0) and w.w_d == pytest.approx(0.0) and w.w_g == pytest.approx(0.0)
    angle_only = best_points(server)
    p.tune.w_g.value = 1.0  # all weight on S_g
    w = server.controller.tuning.weights
    assert w.w_g == pytest.approx(1.0) and w.w_theta + w.w_d == pytest.approx(0.0)
    count_only = best_points(server)
    assert server.controller.frame_id == frame_before, "re-ranking must not capture a new frame"
    assert angle_only.keys() == count_only.keys()
    assert any(angle_only[k] != count_only[k] for k in angle_only), "no chosen point moved"
    # The sliders of every panel show the normalised weights.
    assert (p.tune.w_theta.value, p.tune.w_d.value, p.tune.w_g.value) == pytest.approx(
        (0.0, 0.0, 1.0), abs=1e-3
    )
    p.tune.w_d.value = 0.5  # the moved weight stays; the others share the rest in proportion
    w = server.controller.tuning.weights
    assert (w.w_theta, w.w_d, w.w_g) == pytest.approx((0.0, 0.5, 0.5))
    assert sum(p.last_reply.data[k] for k in ("w_theta", "w_d", "w_g")) == pytest.approx(1)
    server.controller.submit(cmds.ResetTuning(), None)
    assert server.controller.tuning.weights.w_theta == pytest.approx(0.5)


def test_a_viewers_callbacks_are_refused(server):
    v = panel(server, "viewer")
    before = server.controller.tuning.weights
    v.tune.w_theta.value = 0.9
    assert v.last_reply.code == 403
    assert server.controller.tuning.weights == before
    plan = server.controller.snapshot().plan
    assert plan is not None
    v.pick.shown_plan_id = plan.id
    v.pick.approve._impl.value = None  # noqa: SLF001 - buttons have no value; trigger their callbacks instead
    for cb in v.pick.approve._impl.update_cb:  # noqa: SLF001
        cb(None)
    assert v.last_reply.code == 403
    assert server.controller.snapshot().plan is not None and server.controller.snapshot().plan.id == plan.id
    v.pick.mode.value = "automatic"
    assert v.last_reply.code == 403 and server.controller.picking.mode == "manual"


def test_suction_parameters_regrasp_without_a_capture(server):
    p = panel(server, "integrator")
    frame_before = server.controller.frame_id
    n_valid = sum(int((o.candidates.reason == 0).sum()) for o in server.controller.result.objects)
    p.tune.delta.value = 80.0  # only nearly horizontal surfaces stay candidates
    assert p.last_reply.code == 200, p.last_reply
    n_steep = sum(int((o.candidates.reason == 0).sum()) for o in server.controller.result.objects)
    assert n_steep < n_valid
    assert server.controller.frame_id == frame_before
    server.controller.submit(cmds.ResetTuning(), None)
    assert server.controller.tuning.grasp.delta_deg == server.cfg.grasp.delta_deg


def test_bad_values_from_a_browser_are_refused_by_the_server(server):
    p = panel(server, "integrator")
    for bad in (
        lambda: cmds.SetWeights(-1.0, 0.5, 0.5),
        lambda: cmds.SetWeights(0.0, 0.0, 0.0),
        lambda: cmds.SetGrasp(psi=38),
        lambda: cmds.SetGrasp(psi=True),
    ):
        with pytest.raises(cmds.Invalid) as e:
            bad()
        assert e.value.code == 422
    p.pick.mode.value = "fast"  # a dropdown accepts a value outside its options: the server does not
    assert p.last_reply.code == 422 and server.controller.picking.mode == "manual"


def test_clicking_an_object_inspects_it_and_overrides_the_target(server):
    op = panel(server, "operator")
    c = server.controller
    snap = c.snapshot()
    others = [o for o in snap.ranking.objects if o.best is not None and o.id != snap.target]
    assert others
    o = others[0]
    p = o.candidates.points[o.best].astype(float)
    origin = p + np.array([0.0, 0.0, 0.6])
    op.clicked(origin, np.array([0.0, 0.0, -1.0]))
    assert op.vocabulary.clicked_object[0] == o.id
    assert f"Object {o.id}" in op.pick.info.content and "FinalScore" in op.pick.info.content
    assert "Planner: pickable" in op.pick.info.content
    assert c.override == o.id and c.detections_doc["target"] == o.id
    assert c.snapshot().plan is not None and c.snapshot().plan.object_id == o.id
    assert op.pick.target.value.startswith(f"{o.id}:")
    op.pick.target.value = "auto"
    assert c.override is None and c.detections_doc["target"] == c.ranking.alg1_target


def test_teach_by_example_from_a_click(server):
    p = panel(server, "integrator")
    c = server.controller
    snap = c.snapshot()
    o = next(o for o in snap.ranking.objects if o.best is not None)
    point = o.candidates.points[o.best].astype(float)
    p.pick.click_target.value = False
    p.clicked(point + np.array([0.0, 0.0, 0.6]), np.array([0.0, 0.0, -1.0]))
    assert p.vocabulary.clicked_object[0] == o.id
    p.vocabulary.category.value = "bottle"
    assert p.vocabulary.cat_name.value == "bottle"  # the form shows the chosen category
    for cb in p.vocabulary.teach._impl.update_cb:  # noqa: SLF001 - press the button
        cb(None)
    assert p.last_reply.code == 200 and "bottle" in p.last_reply.message, p.last_reply
    store = json.loads(Path(server.cfg.classification.exemplar_file).read_text())
    assert "bottle" in json.dumps(store)
    before = c.result.object(o.id).label
    for cb in p.vocabulary.reclassify._impl.update_cb:  # noqa: SLF001
        cb(None)
    # Taught as its true category earlier and now as a bottle too: no longer confidently its old label.
    assert c.result.object(o.id).label != before


def test_a_rejected_candidate_shows_its_reason(server):
    from app.drawing import describe, md
    from pipeline.result import REASONS

    snap = server.controller.snapshot()
    shown = 0
    for o in snap.ranking.objects:
        bad = np.nonzero(o.candidates.reason != 0)[0]
        if len(bad):
            i = int(bad[0])
            text = describe(snap.ranking, o.id, o.candidates.points[i])
            assert f"rejected, **{md(REASONS[int(o.candidates.reason[i])])}**" in text
            shown += 1
    assert shown > 0
    unpickable = [o for o in snap.ranking.objects if o.best is None]
    for o in unpickable:
        assert f"Not pickable: {md(o.rejected)}" in describe(snap.ranking, o.id, None)


def press(button) -> None:
    for cb in button._impl.update_cb:  # noqa: SLF001 - press the button
        cb(None)


def test_the_picks_chart_runs_on_the_wall_clock(server):
    """uPlot's time axis reads seconds since the epoch: the series must hold today's times (not 0, which
    it shows as 1970), start at the session's start and run up to now."""
    import time

    server.controller.submit(cmds.Capture(), None)  # a frame redraws the status
    t = np.asarray(server.dashboard.status.chart.data[0], float)
    now = time.time()
    assert len(t) >= 2 and np.all(np.diff(t) >= 0)
    assert abs(t[0] - server.dashboard.status.started_t) < 1e-6 and now - 3600 < t[0] <= now
    assert now - 60 < t[-1] <= now + 1
    from app.gui.status import chart_data

    tt, a, s = chart_data([(now - 5, 1, 0), (now - 2, 2, 1)], now - 10, now)
    assert list(tt) == [now - 10, now - 5, now - 5, now - 2, now - 2, now]  # steps, not ramps
    assert list(a) == [0, 0, 1, 1, 2, 2] and list(s) == [0, 0, 0, 0, 1, 1]


def test_vocabulary_edits_show_at_once_and_keep_the_form_on_the_category(server):
    p = panel(server, "integrator")
    p.vocabulary.category.value = "(new)"
    p.vocabulary.cat_name.value = "mug"
    p.vocabulary.cat_prompts.value = "a mug; a coffee cup"
    press(p.vocabulary.cat_save)
    assert p.last_reply.code == 200, p.last_reply
    assert "**mug**" in p.vocabulary.vocab_md.content  # no wait for the next frame
    assert p.vocabulary.category.value == "mug"  # a second save edits it instead of adding a twin
    p.vocabulary.cat_name.value = "cup"
    press(p.vocabulary.cat_save)
    names = [c["name"] for c in server.controller.vocabulary.vocabulary_json()["categories"]]
    assert "cup" in names and "mug" not in names and p.vocabulary.category.value == "cup"
    assert "**cup**" in p.vocabulary.vocab_md.content and "**mug**" not in p.vocabulary.vocab_md.content
    trays = server.dashboard.scene._places_key  # noqa: SLF001 - the trays drawn in the scene follow
    assert "cup" in [n for n, _ in trays] and "mug" not in [n for n, _ in trays]
    press(p.vocabulary.cat_remove)
    assert "cup" not in [c["name"] for c in server.controller.vocabulary.vocabulary_json()["categories"]]
    assert p.vocabulary.category.value == "(new)" and p.vocabulary.cat_name.value == ""
    before = server.controller.vocabulary.vocabulary_json()
    press(p.vocabulary.cat_remove)  # nothing chosen: refused in the panel, nothing removed
    assert p.last_reply.code == 409 and server.controller.vocabulary.vocabulary_json() == before


def test_a_stopped_recording_is_listed_and_chosen_for_replay(server):
    p = panel(server, "operator")
    press(p.record.replay)  # nothing chosen yet: refused with a reason, no request with "-"
    assert p.last_reply.code == 409 and "choose a recording" in p.last_reply.message
    press(p.record.rec_start)
    assert p.last_reply.code == 200, p.last_reply
    assert "**Recording**" in server.dashboard.status.status_md.content
    press(p.record.rec_stop)
    name = p.last_reply.data["name"]
    assert name in p.record.recording.options and p.record.recording.value == name
    assert "**Recording**" not in server.dashboard.status.status_md.content


def test_a_viewer_cannot_change_the_shared_colour_mode(server):
    v = panel(server, "viewer")
    op = panel(server, "operator")
    assert server.dashboard.scene.color_mode == "image"
    v.view.color_mode.value = "instance"
    assert v.last_reply.code == 409 and server.dashboard.scene.color_mode == "image"
    assert v.view.color_mode.value == "image"  # shown back as it is
    op.view.color_mode.value = "instance"
    assert server.dashboard.scene.color_mode == "instance" and v.view.color_mode.value == "instance"
    op.view.color_mode.value = "image"
    assert server.dashboard.scene.color_mode == "image"


def test_clicking_an_unpickable_object_explains_it_without_a_refusal(server):
    op = panel(server, "operator")
    c = server.controller
    assert c.submit(cmds.SetGrasp(cup_radius_m=0.05), None).ok  # a 10 cm cup fits on few surfaces
    try:
        snap = c.snapshot()
        bad = [o for o in snap.ranking.objects if o.best is None]
        assert bad, "a 10 cm cup should leave some object without a suction point"
        # Click straight down onto the top of one of them (its highest cloud point).
        scene = server.dashboard.scene
        o = next(o for o in bad if (scene.cloud_labels == o.id).any())
        pts = scene.cloud.points[scene.cloud_labels == o.id].astype(float)
        top = pts[np.argmax(pts[:, 2])]
        op.last_reply = None
        override = c.override
        op.clicked(top + np.array([0.0, 0.0, 0.6]), np.array([0.0, 0.0, -1.0]))
        assert op.vocabulary.clicked_object[0] == o.id
        assert "Not pickable" in op.pick.info.content and op.last_reply is None and c.override == override
    finally:
        c.submit(cmds.ResetTuning(), None)


def test_an_expired_plan_is_offered_afresh_on_the_same_frame(server):
    """A plan nobody decided on within executor.approval_ttl_s is replaced (the one on screen can always be
    approved), without a new capture and keeping the operator's override."""
    import time

    from dashboard_helpers import wait_for

    c = server.controller
    wait_for(lambda: c.snapshot().plan is not None, 20, "a plan")
    old, frame = c.snapshot().plan, c.frame_id
    object.__setattr__(old, "expires_at", time.time() - 1.0)  # as if a minute had passed
    wait_for(lambda: c.snapshot().plan is not None and c.snapshot().plan.id != old.id, 20, "a fresh plan")
    assert c.frame_id == frame and c.snapshot().plan.object_id == old.object_id
    assert c.snapshot().plan.expires_at > time.time() + 0.5 * server.cfg.executor.approval_ttl_s
    p = panel(server, "operator")
    assert c.snapshot().plan.id in p.pick.plan_md.content and "approvable until" in p.pick.plan_md.content


def test_the_twin_shows_its_tool_and_what_it_carries(server):
    from robot import kinematics

    scene = server.dashboard.scene
    q = np.asarray(server.cfg.robot.home_q, float)
    scene.update_twin(q, holding=True)
    twin = scene.twin
    f = kinematics.link_frames(q)[-1]
    cup = np.asarray(server.cfg.robot.base_in_world) + f[:3, 3] + f[:3, 2] * server.cfg.robot.tool_offset_m
    assert np.allclose(twin.held.position, cup, atol=1e-6)
    # The tool hangs from the flange, its lip ends at the cup (the mesh is in the flange frame).
    assert np.allclose(twin.tool.position, cup - f[:3, 2] * server.cfg.robot.tool_offset_m, atol=1e-6)
    assert np.isclose(twin.tool.vertices[:, 2].max(), server.cfg.robot.tool_offset_m, atol=1e-6)
    lip = twin.tool.vertices[np.isclose(twin.tool.vertices[:, 2], server.cfg.robot.tool_offset_m)]
    assert np.isclose(np.linalg.norm(lip[:, :2], axis=1).max(), server.cfg.grasp.cup_radius_m, rtol=1e-3)
    scene.update_twin(q, holding=False)
    assert twin.held is None


def test_the_twins_urdf_is_the_kinematics_of_the_planner():
    """The drawn arm (the URDF's tool0 from its `base`) is where `robot.kinematics` puts the flange."""
    from app.twin import load_ur5e
    from robot import kinematics

    urdf = load_ur5e()
    assert sum(len(g.faces) for g in urdf.scene.geometry.values()) > 10000  # meshes, not sticks
    rng = np.random.default_rng(3)
    for q in rng.uniform(-np.pi, np.pi, (5, 6)):
        urdf.update_cfg(q)
        assert np.allclose(urdf.get_transform("tool0", "base"), kinematics.link_frames(q)[-1], atol=1e-6)


def test_a_rejected_candidate_also_names_the_nearest_valid_one(server):
    from app.drawing import describe

    snap = server.controller.snapshot()
    for o in snap.ranking.objects:
        bad = np.nonzero(o.candidates.reason != 0)[0]
        if len(bad) and (o.candidates.reason == 0).any():
            text = describe(snap.ranking, o.id, o.candidates.points[int(bad[0])])
            assert "Nearest valid candidate #" in text and "| S<sub>θ</sub> surface angle |" in text
            return
    pytest.skip("no object with both rejected and valid candidates")


def test_a_redraw_does_not_undo_an_edit_on_its_way_and_a_refused_edit_is_undone(server):
    """A browser's new value lands in the handle before its callback runs on viser's pool; a redraw of the
    controller's unchanged state in between must leave it (it once turned "manual" back into
    "automatic" during a pick). A refused edit shows the controller's value again."""
    c = server.controller
    p = panel(server, "operator")
    assert c.picking.mode == "manual" and p.pick.mode.value == "manual"
    p.pick.mode._impl.value = "automatic"  # noqa: SLF001 - the browser's message, before the callback
    p.sync(c.snapshot())  # a redraw (executor event, new frame) in between
    assert p.pick.mode.value == "automatic"
    for cb in p.pick.mode._impl.update_cb:  # noqa: SLF001 - now the callback runs
        cb(None)
    assert p.last_reply.code == 200 and c.picking.mode == "automatic"
    p.pick.mode.value = "manual"
    assert c.picking.mode == "manual"
    v = panel(server, "viewer")
    v.pick.mode.value = "automatic"
    assert v.last_reply.code == 403 and c.picking.mode == "manual" and v.pick.mode.value == "manual"


def test_a_failed_pick_point_is_not_offered_again(server):
    # The controller applies its failure memory to every result (as the bench does): after a failure at
    # the chosen point, the next ranking rejects the candidates there as failed_before.
    from pipeline.result import REASONS

    c = server.controller
    snap = c.snapshot()
    target = snap.ranking.object(snap.target)
    failed_point = target.candidates.points[target.best].astype(float)
    c.memory.record(failed_point, False, "leak")
    try:
        assert c.submit(cmds.Reclassify(), None).ok
        obj = c.snapshot().ranking.object(target.id)
        near = np.linalg.norm(obj.candidates.points - failed_point, axis=1) < 0.01
        # Valid candidates there are now failed_before; those rejected for another reason keep it.
        assert np.any(obj.reason[near] == REASONS.index("failed_before"))
        assert not np.any(obj.reason[near] == 0)
        if obj.best is not None:
            assert np.linalg.norm(obj.candidates.points[obj.best] - failed_point) >= 0.01
    finally:
        c.memory.clear()
        c.submit(cmds.Reclassify(), None)


def test_controls_offer_what_the_server_accepts_and_frame_state_is_dropped_with_its_frame(server):
    c = server.controller
    op = panel(server, "operator")
    assert c.submit(cmds.SetMode("manual"), None).ok  # an earlier test may have left it automatic
    wait_for(lambda: not c.executor.status().busy, 60, "the cell to be idle")
    assert c.submit(cmds.Capture(), None).ok
    wait_for(lambda: c.snapshot().plan is not None, 20, lambda: f"a plan ({c.picking.refusal})")
    snap = c.snapshot()
    assert not op.pick.approve.disabled
    assert not op.pick.skip.disabled and op.pick.ack.disabled
    assert panel(server, "viewer").pick.approve.disabled  # the role, as before
    # A click's info belongs to its frame: a new frame replaces it instead of leaving "target set" around.
    o = next(o for o in snap.ranking.objects if o.best is not None)
    op.pick.click_target.value = False
    op.clicked(o.candidates.points[o.best] + np.array([0.0, 0.0, 0.6]), np.array([0.0, 0.0, -1.0]))
    assert op.pick.info.content.startswith(f"Frame {snap.frame_id}:")
    try:
        assert c.submit(cmds.Stop(), None).ok
        wait_for(lambda: c.snapshot().executor.state == "stopped", 10, "the stop")
        # While stopped: no approval would be accepted, so Approve is off; Acknowledge is what helps. The
        # panel follows the controller's publication of the executor's new state, a moment after the
        # executor itself reports it (a loaded clean clone's run read the panel in between).
        wait_for(
            lambda: op.pick.approve.disabled and op.pick.skip.disabled and not op.pick.ack.disabled,
            10,
            "Approve and Skip off, Acknowledge on",
        )
    finally:
        assert c.submit(cmds.Acknowledge(), None).ok
    wait_for(lambda: op.pick.ack.disabled, 10, "Acknowledge off")
    assert c.submit(cmds.Capture(), None).ok
    new = c.snapshot().frame_id
    assert new > snap.frame_id and op.pick.info.content.startswith(f"Frame {new}: click an object")
    assert op.vocabulary.clicked_object is None and "click again" in op.vocabulary.clicked_md.content
    # A new category starts empty, not with the fields of the one shown before.
    p = panel(server, "integrator")
    p.vocabulary.category.value = "box"
    assert p.vocabulary.cat_name.value == "box"
    p.vocabulary.category.value = "(new)"
    assert p.vocabulary.cat_name.value == "" and p.vocabulary.cat_prompts.value == ""
