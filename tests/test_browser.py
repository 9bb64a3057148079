"""The dashboard in Debian's Chromium (Playwright, software WebGL): log in, the point cloud arrives, a
weight slider moves the chosen point, a click overrides the target, an approved pick is executed by the
simulated arm, and a viewer cannot approve. Small scene (6 objects, ~15k cloud points)."""

from __future__ import annotations

import time

import numpy as np
import pytest
from dashboard_helpers import PASSWORDS, TOKEN, make_server, teach_ground_truth, wait_for

from pipeline.ranking import rank
from robot.planning import PickPlan, plan_pick

pytestmark = [pytest.mark.browser, pytest.mark.slow]

sync_api = pytest.importorskip("playwright.sync_api")
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--use-gl=angle",
    "--use-angle=swiftshader-webgl",
    "--enable-unsafe-swiftshader",
]
READY = "() => !document.body.innerText.includes('Connecting...')"
HAS_NODE = "(n) => window.__viserMutable?.nodeRefFromName[n] != null"
NODE_POS = """(n) => { const r = window.__viserMutable.nodeRefFromName[n];
  if (!r) return null; const v = r.position.clone(); r.getWorldPosition(v); return [v.x, v.y, v.z]; }"""
# Screen position of a point given in the scene's world frame (through the parent of a known node).
PROJECT = """([ref, p]) => { const m = window.__viserMutable; const r = m.nodeRefFromName[ref];
  const v = r.position.clone().set(p[0], p[1], p[2]); r.parent.localToWorld(v); v.project(m.camera);
  const b = m.canvas.getBoundingClientRect();
  return [b.left + (v.x + 1) / 2 * b.width, b.top + (1 - v.y) / 2 * b.height]; }"""


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    s = make_server(tmp_path_factory.mktemp("browser"), seed=2)  # a can on top: weights move its point
    teach_ground_truth(s)
    yield s
    s.close()


@pytest.fixture(scope="module")
def browser():
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path="/usr/bin/chromium", headless=True, args=CHROMIUM_ARGS)
        yield b
        b.close()


def labelled_input(page, label: str):
    flex = page.locator("label", has_text=label).first.locator(
        "xpath=ancestor::div[contains(@class,'mantine-Flex-root')][1]"
    )
    return flex.locator("input:not([type=hidden])").last


def chosen_point(ranking) -> tuple | None:
    o = ranking.object(ranking.target)
    return None if o is None else tuple(float(x) for x in o.point()[0])


def slider_value_that_moves_the_chosen_point(server) -> float:
    """A w_theta for which the re-ranked frame has another chosen point (a ranking of its own)."""
    snap = server.controller.snapshot()
    now = chosen_point(snap.ranking)
    for v in (0.0, 1.0, 0.1, 0.9, 0.3, 0.7):
        # What the w_theta slider asks for, on the same frame.
        trial = rank(snap.result, snap.weights.with_weight(0, v), server.controller.memory)
        if chosen_point(trial) != now:
            return v
    pytest.fail("no w_theta moves the chosen point in this scene")


def login(browser, server, user: str):
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    page.goto(server.url + "/")
    assert page.url.endswith("/login")
    page.fill("#name", user)
    page.fill("#password", PASSWORDS[user])
    page.click("button[type=submit]")
    page.wait_for_url(server.url + "/")
    page.wait_for_function(READY, timeout=60000)
    return page


def test_integrator_tunes_overrides_and_approves_a_pick(browser, server):
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    page.goto(f"{server.url}/?token={TOKEN}")  # the start-up link
    page.wait_for_function(READY, timeout=60000)
    page.wait_for_function(HAS_NODE, arg="/cloud", timeout=60000)  # the point cloud arrived
    page.wait_for_function(HAS_NODE, arg="/chosen/point", timeout=30000)
    assert server.dashboard.scene.cloud_bytes > 0 and len(server.dashboard.scene.cloud.points) < 20000
    before = page.evaluate(NODE_POS, "/chosen/point")

    value = slider_value_that_moves_the_chosen_point(server)
    page.get_by_role("tab", name="Tune").click()
    box = labelled_input(page, "w_theta")
    box.fill(str(value))
    box.press("Enter")
    wait_for(lambda: abs(server.controller.tuning.weights.w_theta - value) < 0.01, 20, "the weight change")
    page.wait_for_function(
        "([n, b]) => { const r = window.__viserMutable.nodeRefFromName[n]; if (!r) return false;"
        " const v = r.position.clone(); r.getWorldPosition(v);"
        " return Math.hypot(v.x - b[0], v.y - b[1], v.z - b[2]) > 1e-4; }",
        arg=["/chosen/point", before],
        timeout=30000,
    )

    # Click another pickable object in the scene: it becomes the target.
    c = server.controller
    snap = c.snapshot()
    page.get_by_role("tab", name="Pick").click()
    others = []
    q_now = server.cell.arm.state().q
    for o in snap.ranking.objects:
        plannable = isinstance(
            plan_pick(snap.ranking, o.id, snap.frame_id, server.cfg, q_now, time.time), PickPlan
        )
        if o.best is not None and o.id != snap.target and plannable:
            # A point on the object's near side: its label floats above the centroid and takes clicks.
            ok = np.nonzero(o.reason == 0)[0]
            near = o.candidates.points[ok[np.argsort(o.candidates.points[ok, 1])[len(ok) // 6]]]
            eye = np.asarray(server.dashboard.server.initial_camera.position, float)
            hit = server.dashboard.scene.pick_object(eye, near - eye)
            if hit is None or hit[0] != o.id:
                continue  # hidden behind the bin's wall from the browser's camera
            x, y = page.evaluate(PROJECT, ["/chosen/point", [float(v) for v in near]])
            others.append((abs(x - 440) + abs(y - 400), x, y, o))  # the clearest view: left of the panel
    _, x, y, other = min(others, key=lambda t: t[0])
    page.mouse.click(x, y)
    panel = next(p for p in server.dashboard.panels.values() if p.who.name == "token")
    wait_for(
        lambda: c.override == other.id,
        20,
        f"object {other.id} to become the target: {panel.pick.info.content}",
    )
    wait_for(
        lambda: c.snapshot().plan is not None and c.snapshot().plan.object_id == other.id,
        20,
        f"a plan for it ({c.picking.refusal})",
    )
    page.wait_for_function(f"() => document.body.innerText.includes('object {other.id} ')", timeout=20000)

    remaining = len(server.cell.joint_states and server.controller.result.objects)
    page.get_by_role("button", name="Approve pick").click()
    wait_for(lambda: c.stats.successes >= 1, 120, "the simulated arm to pick the object")
    assert c.stats.attempts >= 1
    wait_for(lambda: c.frame_id >= snap.frame_id + 1, 60, "a new frame after the pick")
    wait_for(lambda: len(c.result.objects) < remaining, 30, "one object fewer in the bin")
    # Every browser hears how the pick ended; the History lists it; the Status counts it.
    page.locator(".mantine-Notification-root", has_text=f"Picked object {other.id}").wait_for(timeout=30000)
    page.wait_for_function("() => document.body.innerText.includes('1 of 1 attempts')", timeout=30000)
    assert "success" in server.dashboard.status.history_md.content
    page.close()


def test_a_viewer_sees_but_cannot_approve(browser, server):
    c = server.controller
    wait_for(lambda: c.snapshot().plan is not None, 60, "a plan")
    plan = c.snapshot().plan
    page = login(browser, server, "vera")
    page.wait_for_function(HAS_NODE, arg="/cloud", timeout=60000)
    page.wait_for_function("() => document.body.innerText.includes('(viewer)')", timeout=20000)
    button = page.get_by_role("button", name="Approve pick")
    assert button.is_disabled()
    button.click(force=True)  # a disabled button does nothing; the server would refuse anyway
    page.wait_for_timeout(500)
    assert c.snapshot().plan is not None and c.snapshot().plan.id == plan.id and c.stats.attempts == 1
    page.close()
