"""The dashboard's layouts in Debian's Chromium: on a desktop (1280x800), a tablet (1024x768) and a phone
held upright (390x844) the whole bin is on the canvas (drawn at full opacity) and under nothing else,
Stop is on the screen and on top, and Approve and Acknowledge can be reached (scrolled to if need be) and
are not covered."""

from __future__ import annotations

import time

import numpy as np
import pytest
from dashboard_helpers import make_server
from test_browser import HAS_NODE, PROJECT, login

from app.scene import initial_view
from bench.browser import VIEW

pytestmark = [pytest.mark.browser, pytest.mark.slow]

sync_api = pytest.importorskip("playwright.sync_api")
LAYOUTS = [(1280, 800), (1024, 768), (390, 844)]
# What is on top at a point of the page: "canvas", "stop", or the text of the element's button or tag.
ON_TOP = """([x, y]) => { const e = document.elementFromPoint(x, y); if (!e) return null;
  if (e.closest('#s2g-stop')) return 'stop'; if (e.tagName === 'CANVAS') return 'canvas';
  const b = e.closest('button'); return b ? 'button:' + b.innerText.trim() : e.tagName; }"""
STOP_BOX = """() => { const r = document.getElementById('s2g-stop').getBoundingClientRect();
  return [r.left, r.top, r.right, r.bottom]; }"""


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    s = make_server(tmp_path_factory.mktemp("layout"), seed=2)
    yield s
    s.close()


def bin_corners(cfg) -> list[list[float]]:
    lo, hi = np.asarray(cfg.workspace.min, float), np.asarray(cfg.workspace.max, float)
    return [
        [float(x), float(y), float(z)] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])
    ]


@pytest.mark.parametrize(("width", "height"), LAYOUTS, ids=[f"{w}x{h}" for w, h in LAYOUTS])
def test_the_bin_stop_and_pick_controls_fit_the_layout(browser, server, width, height):
    page = login(browser, server, "ingrid", width, height)  # the start-up link works only once
    page.wait_for_function(HAS_NODE, arg="/cloud", timeout=60000)
    page.wait_for_function("() => document.getElementById('s2g-stop').dataset.ready === '1'")
    # The server fits the view to this canvas at the browser's first camera report.
    deadline = time.monotonic() + 30
    while True:
        view = page.evaluate(VIEW)
        want, _ = initial_view(server.cfg, view["aspect"], np.deg2rad(view["fov"]), view["width"] <= 576)
        if np.allclose(view["at"], want, atol=2e-3):
            break
        assert time.monotonic() < deadline, f"the view {view} was not fitted to the canvas: {want}"
        page.wait_for_timeout(200)
    # viser keeps the canvas at 5 % opacity until its environment map has loaded: a page policy that
    # blocks loading it (a data: URL) leaves the whole scene washed out.
    page.wait_for_function(
        "() => getComputedStyle(window.__viserMutable.canvas).opacity === '1'", timeout=30000
    )
    page.wait_for_timeout(500)

    # Software WebGL (this machine) makes viser show a notice over the top left; an operator closes it.
    notice = page.locator(".mantine-Notification-root", has_text="Software WebGL")
    if notice.count():
        notice.locator("button").first.click()
        notice.wait_for(state="detached", timeout=10000)
    left, top, right, bottom = page.evaluate(STOP_BOX)
    assert 0 <= left and right <= width and 0 <= top and bottom <= height
    assert page.evaluate(ON_TOP, [(left + right) / 2, (top + bottom) / 2]) == "stop"

    for corner in bin_corners(server.cfg):
        x, y = page.evaluate(PROJECT, ["/cloud", corner])
        assert 0 <= x <= width and 0 <= y <= height, (
            f"bin corner {corner} off the screen at ({x:.0f}, {y:.0f})"
        )
        assert page.evaluate(ON_TOP, [x, y]) == "canvas", f"bin corner {corner} covered at ({x:.0f}, {y:.0f})"

    for name in ("Approve pick", "Acknowledge fault"):
        button = page.get_by_role("button", name=name)
        button.scroll_into_view_if_needed()
        page.wait_for_timeout(300)
        box = button.bounding_box()
        assert box is not None, name
        cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
        assert 0 <= cx <= width and 0 <= cy <= height, f"{name} at ({cx:.0f}, {cy:.0f})"
        assert page.evaluate(ON_TOP, [cx, cy]) == f"button:{name}", f"{name} covered at ({cx:.0f}, {cy:.0f})"
    page.close()
