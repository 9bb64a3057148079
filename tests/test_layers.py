"""The layers import only downwards: core <- pipeline <- robot <- sim <- app (README, "Where things are").
Read from the source with `ast` (module level and inside functions alike), so a lazy import counts too."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ["core", "pipeline", "robot", "sim", "app"]


def imported_packages(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module.split(".")[0])
    return out


def test_no_layer_imports_one_above_it_or_the_tests_or_the_benchmarks():
    wrong = []
    for rank, layer in enumerate(LAYERS):
        above = set(LAYERS[rank + 1 :]) | {"tests", "bench"}
        for path in sorted((ROOT / layer).rglob("*.py")):
            bad = imported_packages(path) & above
            if bad:
                wrong.append(f"{path.relative_to(ROOT)} imports {', '.join(sorted(bad))}")
    assert not wrong, "\n".join(wrong)
