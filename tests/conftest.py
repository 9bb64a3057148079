"""Shared pytest fixtures."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator

import pytest
from hypothesis import settings

from bench.browser import launch
from robot.fake_ur.process import FakeURProcess, start_fake_ur


@pytest.fixture(scope="module")
def browser() -> Iterator[object]:
    """One headless Chromium per test module, driven by Playwright (skipped where Playwright is missing)."""
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as p:
        b = launch(p)
        yield b
        b.close()


@pytest.fixture
def fake_ur() -> Iterator[Callable[..., FakeURProcess]]:
    """A factory that starts UR controller emulators for one test and stops them afterwards.

    `fake_ur(host=None, speed=1.0, objects=(), extra_args=(), timeout_s=10.0) -> FakeURProcess`; each call
    starts a `seg2grasp fake-ur` subprocess on its own 127.0.0.N (see robot/fake_ur/process.py).
    """
    with contextlib.ExitStack() as stack:

        def start(**kwargs: object) -> FakeURProcess:
            return stack.enter_context(start_fake_ur(**kwargs))  # type: ignore[arg-type]

        yield start


# Property tests (hypothesis) run derandomised, with no example database on disk and no per-example deadline
# (a loaded 2-core machine is slow), so that CI sees the same examples on every run.
settings.register_profile("ci", derandomize=True, database=None, deadline=None, print_blob=True)
settings.load_profile("ci")
