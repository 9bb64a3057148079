"""The web Stop in Debian's Chromium while a pick runs at real speed and the scene streams: the page's own
fixed control (`app.stop_control`) stops the arm, by a press and by Esc, never moves, fits every layout,
and a viewer's is disabled. The latency is measured and printed here (and by `python -m bench.bench_stop`),
not asserted against a target: this machine is shared."""

from __future__ import annotations

import time

import pytest
from dashboard_helpers import PASSWORDS, TOKEN, make_server, teach_ground_truth, wait_for
from test_browser import CHROMIUM_ARGS, HAS_NODE, READY

from app.control import commands as cmds

pytestmark = [pytest.mark.browser, pytest.mark.slow]

sync_api = pytest.importorskip("playwright.sync_api")
BOX = """() => { const r = document.getElementById('s2g-stop-button').getBoundingClientRect();
  return [r.left, r.top, r.width, r.height]; }"""


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    s = make_server(tmp_path_factory.mktemp("stop"), seed=2, time_scale=1.0)  # picks at real speed
    teach_ground_truth(s)
    yield s
    s.close()


@pytest.fixture(scope="module")
def browser():
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path="/usr/bin/chromium", headless=True, args=CHROMIUM_ARGS)
        yield b
        b.close()


def start_pick(server) -> int:
    """Approve the offered plan and wait until the arm moves; returns the executor's last event number."""
    c = server.controller
    wait_for(lambda: c.snapshot().plan is not None and not c.executor.status().busy, 60, "a plan")
    assert c.submit(cmds.Approve(c.snapshot().plan.id), None).code == 202
    wait_for(lambda: c.executor.state == "moving", 30, "the arm to move")
    time.sleep(0.5)  # well into the move, with the twin streaming
    return c.executor.events()[-1].seq


def stop_latency(server, seq: int, t_press: float) -> float:
    c = server.controller
    wait_for(lambda: any(e.reason == "stop requested" for e in c.executor.events(seq)), 30, "the stop")
    ev = next(e for e in c.executor.events(seq) if e.reason == "stop requested")
    wait_for(lambda: c.executor.state == "stopped", 10, "the arm to stop")
    return (ev.timestamp - t_press) * 1e3


def recover(server) -> None:
    c = server.controller
    assert c.submit(cmds.Acknowledge(), None).ok
    c.submit(cmds.Capture(), None)


def test_the_fixed_stop_stops_a_running_pick_and_never_moves(browser, server):
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    page.goto(f"{server.url}/?token={TOKEN}")
    page.wait_for_function(READY, timeout=60000)
    page.wait_for_function(HAS_NODE, arg="/cloud", timeout=60000)
    page.wait_for_function("() => document.getElementById('s2g-stop').dataset.ready === '1'")
    assert "Not a safety stop" in page.inner_text("#s2g-stop")
    before = page.evaluate(BOX)
    latencies = []
    seq = start_pick(server)
    box = page.evaluate(BOX)
    assert box == before  # the plan line and the status changed; the Stop did not move
    x, y = box[0] + box[2] / 2, box[1] + box[3] / 2
    t = time.time()
    page.mouse.click(x, y)
    latencies.append(stop_latency(server, seq, t))
    recover(server)
    seq = start_pick(server)
    t = time.time()
    page.keyboard.press("Escape")
    latencies.append(stop_latency(server, seq, t))
    recover(server)
    assert page.evaluate(BOX) == before
    print(f"web Stop: press -> executor {', '.join(f'{ms:.0f}' for ms in latencies)} ms")
    page.close()


@pytest.mark.parametrize(("width", "height"), [(1024, 768), (390, 844)])
def test_the_stop_is_on_screen_and_clear_of_the_panel_on_small_layouts(browser, server, width, height):
    page = browser.new_page(viewport={"width": width, "height": height})
    page.goto(f"{server.url}/?token={TOKEN}")
    page.wait_for_function(READY, timeout=60000)
    left, top, w, h = page.evaluate(BOX)
    assert left >= 0 and top >= 0 and left + w <= width and top + h <= height
    assert w >= 44 and h >= 44  # a finger's target
    # Nothing of the page covers it: the element under its centre is the Stop itself.
    hit = page.evaluate(f"() => document.elementFromPoint({left + w / 2}, {top + h / 2}).id")
    assert hit == "s2g-stop-button"
    page.close()


def test_a_viewers_stop_is_disabled(browser, server):
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    page.goto(server.url + "/")
    page.fill("#name", "vera")
    page.fill("#password", PASSWORDS["vera"])
    page.click("button[type=submit]")
    page.wait_for_url(server.url + "/")
    page.wait_for_function(READY, timeout=60000)
    assert page.locator("#s2g-stop-button").is_disabled()
    seq = server.controller.executor.events()[-1].seq
    page.keyboard.press("Escape")
    page.wait_for_timeout(500)
    assert not any(e.reason == "stop requested" for e in server.controller.executor.events(seq))
    page.close()
