"""`seg2grasp cameras`: list the RGB-D cameras connected now (backend, model, serial, firmware) and exit.

Examples:

    seg2grasp cameras
    seg2grasp cameras --json

With no camera it says so and exits 0; a backend whose SDK is not installed (the optional `orbbec` and
`azure-kinect` extras) is named with what to install. Devices are listed without starting any stream.
"""

from __future__ import annotations

import argparse
import dataclasses
import json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = "Examples:\n\n" + __doc__.split("Examples:\n\n", 1)[1] + "\nSee docs/cameras.md."
    parser.add_argument("--json", action="store_true", help="print {cameras: [...], notes: [...]} as JSON")


def run(args: argparse.Namespace) -> int:
    from robot.cameras import list_cameras

    found, notes = list_cameras()
    if args.json:
        print(json.dumps({"cameras": [dataclasses.asdict(c) for c in found], "notes": notes}, indent=1))
        return 0
    if not found:
        print("no camera connected")
    for c in found:
        print(f"{c.backend:13} {c.model:40} serial {c.serial:16} firmware {c.firmware}")
    for note in notes:
        print(f"note: {note}")
    return 0
