"""The paper's bin study on full heaps, all three planners, without the rest of `bench --paper`: HARD
composition, 25 objects, camera 0.5 m, the yellow bin, the basket and the white box, 3 sets (seeds 0-2)
each, on the executor's path with the built-in defaults (the paper's choices).

    .venv/bin/python -m bench.bin_study      # a line per row; the JSON in --out (default bin_study.json)
"""

from __future__ import annotations

import argparse
import json
import time

from core.config import load_config
from sim.bench import Bench, summarise

BINS = ("yellow", "basket", "white")
PLANNERS = ("seg2grasp", "highest-point", "mask-centroid")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sets", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="bin_study.json")
    args = ap.parse_args()
    bench = Bench(load_config(None))
    out: dict[str, dict] = {}
    t0 = time.time()
    try:
        for b in BINS:
            for planner in PLANNERS:
                seeds = range(args.seed, args.seed + args.sets)
                sets = [bench.run_set("hard", s, planner, b, 0.5, n_objects=25) for s in seeds]
                doc = summarise("hard", sets)
                out[f"{b}|{planner}"] = doc
                keys = ("pr", "or", "sr", "attempts", "successes", "objects", "removed")
                print(b, planner, {k: doc[k] for k in keys}, doc["failures"], f"{time.time() - t0:.0f} s")
                with open(args.out, "w") as f:
                    json.dump(out, f, indent=1)
    finally:
        bench.close()


if __name__ == "__main__":
    main()
