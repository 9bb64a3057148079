"""The simulated cell's *Refill bin*: a new heap of the same level after picks (the demo no longer ends
when the bin is empty), refused while the arm is busy, during a replay, for a viewer, and on a cell that
is not simulated; the button is offered only where the server would accept it."""

from __future__ import annotations

import pytest
from dashboard_helpers import make_server, wait_for

from app.auth import Principal
from app.control import commands as cmds

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    s = make_server(tmp_path_factory.mktemp("refill"), seed=3, n_objects=4, start=False, time_scale=0.3)
    yield s
    s.close()


def test_refill_after_a_pick_brings_a_new_heap(server):
    c = server.controller
    wait_for(lambda: c.snapshot().plan is not None, 60, lambda: f"a plan ({c.picking.refusal})")
    snap = c.snapshot()
    ids_before = {o.id for o in snap.ranking.objects}
    assert c.submit(cmds.Approve(snap.plan.id), None).code == 202
    wait_for(lambda: c.executor.status().busy, 10, "the pick to start")
    # While the arm moves, neither the API nor the button may change the heap under it.
    busy = c.submit(cmds.RefillBin(), Principal("otto", "operator"))
    assert busy.code == 409 and "the arm is busy" in busy.message, busy
    p = server.dashboard.add_panel(Principal("otto", "operator"), server.dashboard.server.gui)
    wait_for(lambda: p.pick.refill is not None and p.pick.refill.disabled, 10, "Refill bin disabled")
    wait_for(lambda: not c.executor.status().busy and c.stats.history, 180, "the pick to end")
    wait_for(lambda: not p.pick.refill.disabled, 20, "Refill bin offered again")

    frame_before = c.frame_id
    viewer = c.submit(cmds.RefillBin(), Principal("vera", "viewer"))
    assert viewer.code == 403, viewer
    p.pick.refill.value = True  # the operator presses it (as a browser's click runs the callback)
    refilled = lambda: p.last_reply is not None and p.last_reply.message.startswith("bin refilled")  # noqa: E731
    wait_for(refilled, 60, "the refill")
    assert p.last_reply.code == 200, p.last_reply
    assert c.frame_id > frame_before, "a new frame is captured at once"
    snap = c.snapshot()
    assert len(snap.ranking.objects) == 4, "the same number of parts as the first heap"
    # A new heap (the next seed): its parts are the simulator's new objects, all in the bin again.
    assert len(snap.frame.gt_objects or {}) == 4 and ids_before
    assert "seed 4" in p.last_reply.message, "the next seed after the first heap's 3"
    assert c.memory.points().shape[0] == 0, "the failure memory was about the old heap"


def test_refill_is_refused_during_a_replay_and_on_a_real_cell(server):
    c = server.controller
    # A replay shows recorded frames: refilling the simulator would not change what is shown.
    assert c.submit(cmds.StartRecording(), None).ok
    assert c.submit(cmds.Capture(), None).ok
    name = c.submit(cmds.StopRecording(), None).data["name"]
    assert c.submit(cmds.Replay(name), None).ok
    r = c.submit(cmds.RefillBin(), None)
    assert r.code == 409 and "replay" in r.message, r
    assert c.submit(cmds.LiveCamera(), None).ok
    # A cell whose bin is not simulated has no refill: refused with the reason, and no button.
    refill, c.refill = c.refill, None
    try:
        r = c.submit(cmds.RefillBin(), None)
        assert r.code == 409 and "only the simulated cell" in r.message, r
        p = server.dashboard.add_panel(Principal("otto", "operator"), server.dashboard.server.gui)
        assert p.pick.refill is None
    finally:
        c.refill = refill
