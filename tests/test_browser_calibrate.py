"""The Calibrate tab in Debian's Chromium: an integrator starts the hand-eye calibration, sees the camera
image with the board, approves the first move and then the rest, accepts the result, and the cell file
holds the camera pose; an operator has no Calibrate tab."""

from __future__ import annotations

import numpy as np
import pytest
from dashboard_helpers import make_server, wait_for
from test_browser import login

from core.config import load_config

pytestmark = [pytest.mark.browser, pytest.mark.slow]
sync_api = pytest.importorskip("playwright.sync_api")


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("browser-calibrate")
    cell_file = tmp / "cell.toml"
    cell_file.write_text("[app]\nport = 8080\n")

    def configure(cfg):
        cfg.calibration.poses = 4

    s = make_server(tmp, configure=configure, config_path=str(cell_file))
    s.cell_file = cell_file
    yield s
    s.close()


def test_an_integrator_calibrates_from_the_browser(browser, server):
    operator = login(browser, server, "otto")
    sync_api.expect(operator.get_by_role("tab", name="Pick")).to_have_count(1, timeout=60000)
    assert operator.get_by_role("tab", name="Calibrate").count() == 0
    operator.close()

    page = login(browser, server, "ingrid")
    page.get_by_role("tab", name="Calibrate").click()
    page.get_by_role("button", name="Start calibration").click()
    approve = page.get_by_role("button", name="Approve move", exact=True)
    sync_api.expect(approve).to_be_enabled(timeout=60000)
    sync_api.expect(page.get_by_text("Waiting: calibration pose 1 of 4")).to_be_visible()
    # The camera image with the board drawn over it (a JPEG data or blob URL, renewed while waiting).
    page.wait_for_function(
        "() => [...document.querySelectorAll('img')].some(i => i.naturalWidth === 480)", timeout=30000
    )
    approve.click()
    wait_for(lambda: server.controller.calibration.view().visited >= 1, 60, "the first pose")
    rest = page.get_by_role("button", name="Approve this and the rest")
    sync_api.expect(rest).to_be_enabled(timeout=60000)
    rest.click()
    accept = page.get_by_role("button", name="Accept and write")
    sync_api.expect(accept).to_be_enabled(timeout=180000)
    sync_api.expect(page.get_by_text("simulator's camera", exact=False)).to_be_visible()
    accept.click()
    wait_for(lambda: server.controller.calibration.view().accepted is not None, 20, "the acceptance")
    stored = load_config(server.cell_file).camera.T_base_camera
    view = server.controller.calibration.view()
    np.testing.assert_allclose(stored, view.result["T_base_camera"], atol=1e-6)
    assert view.accepted is not None and str(server.cell_file) in view.accepted
    page.close()
