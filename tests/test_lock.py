"""requirements.lock agrees with pyproject.toml, and the environment running the tests was installed from it.

`make lock` refreshes the lock (README, "Dependencies"); these tests fail when someone edits the ranges in
pyproject.toml without refreshing it, or runs the suite in an environment that was not installed from it.
"""

from __future__ import annotations

import importlib.metadata
import re
import tomllib
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[1]


def _requirements() -> list[Requirement]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    reqs = [Requirement(r) for r in project["dependencies"]]
    reqs += [Requirement(r) for r in project["optional-dependencies"]["dev"]]
    return [r for r in reqs if r.marker is None or r.marker.evaluate()]


def _lock() -> dict[str, tuple[str, list[str], list[str]]]:
    """name -> (version, hashes, the "via" lines) of every entry of requirements.lock."""
    entries: dict[str, tuple[str, list[str], list[str]]] = {}
    name = ""
    for line in (ROOT / "requirements.lock").read_text().splitlines():
        m = re.match(r"^([A-Za-z0-9._-]+)==([^\s\\;]+)", line)
        if m:
            name = canonicalize_name(m.group(1))
            entries[name] = (m.group(2), [], [])
        elif name and (h := re.search(r"--hash=sha256:([0-9a-f]{64})", line)):
            entries[name][1].append(h.group(1))
        elif name and line.strip().startswith("#"):
            entries[name][2].append(line.strip("# ").strip())
    return entries


def test_every_range_of_pyproject_is_met_by_the_lock() -> None:
    lock = _lock()
    for req in _requirements():
        name = canonicalize_name(req.name)
        assert name in lock, f"{req.name} is in pyproject.toml but not in requirements.lock: run `make lock`"
        version = lock[name][0]
        assert req.specifier.contains(version, prereleases=True), (
            f"requirements.lock pins {req.name}=={version}, outside pyproject.toml's {req}: run `make lock`"
        )


def test_the_lock_names_exactly_the_direct_dependencies_of_pyproject() -> None:
    direct = {canonicalize_name(r.name) for r in _requirements()}
    locked_direct = {
        name for name, (_, _, via) in _lock().items() if any("seg2grasp (pyproject.toml)" in v for v in via)
    }
    assert locked_direct == direct, (
        f"lock and pyproject.toml disagree on the direct dependencies: only in the lock "
        f"{sorted(locked_direct - direct)}, only in pyproject.toml {sorted(direct - locked_direct)}: "
        "run `make lock`"
    )


def test_every_locked_package_has_a_hash() -> None:
    lock = _lock()
    assert len(lock) > 50
    assert [n for n, (_, hashes, _) in lock.items() if not hashes] == []


def test_the_installed_environment_matches_the_lock() -> None:
    mismatched = []
    for name, (version, _, _) in _lock().items():
        try:
            installed = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            installed = None
        if installed != version:
            mismatched.append(f"{name} {installed} (lock {version})")
    assert mismatched == [], "installed versions differ from requirements.lock: run `make venv`"
