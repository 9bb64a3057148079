"""`seg2grasp default-config`: print the documented default cell file.

    seg2grasp default-config > cell.toml     # regenerate the repository's cell.toml after adding a field

Every field of the typed configuration (`core.config`) with its docstring as a comment and its default
value; a test checks that the committed cell.toml is exactly this output.
"""

from __future__ import annotations

import argparse

from core.config import render_default_toml


def add_arguments(parser: argparse.ArgumentParser) -> None:
    del parser  # no options


def run(args: argparse.Namespace) -> int:
    print(render_default_toml(), end="")
    return 0
