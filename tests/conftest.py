"""Shared pytest fixtures."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator

import pytest
from fakeur_fixture import FakeURProcess, start_fake_ur


@pytest.fixture
def fake_ur() -> Iterator[Callable[..., FakeURProcess]]:
    """A factory that starts UR controller emulators for one test and stops them afterwards.

    `fake_ur(host=None, speed=1.0, objects=(), extra_args=(), timeout_s=10.0) -> FakeURProcess`; each call
    starts a `seg2grasp fake-ur` subprocess on its own 127.0.0.N (see tests/fakeur_fixture.py).
    """
    with contextlib.ExitStack() as stack:

        def start(**kwargs: object) -> FakeURProcess:
            return stack.enter_context(start_fake_ur(**kwargs))  # type: ignore[arg-type]

        yield start
