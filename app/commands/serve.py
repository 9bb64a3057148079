"""`seg2grasp serve`: run the operator dashboard.

    seg2grasp serve                                  # simulated cell, weight-free pipeline, 127.0.0.1:8080
    seg2grasp serve --config cell.toml --port 8090   # the backends the cell file names
    seg2grasp serve --host 0.0.0.0                   # listen on every interface (the login still applies)

Prints the login link `http://HOST:PORT/?token=...` (integrator; the token also works as
`Authorization: Bearer <token>`). Ctrl-C stops the dashboard, the arm and the devices.
"""

from __future__ import annotations

import argparse

from core.config import CellConfig, load_config
from pipeline.classify import Classifier


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", help="cell file (default: the simulated cell with built-in defaults)")
    parser.add_argument("--host", default=None, help="address to listen on (default: app.host, 127.0.0.1)")
    parser.add_argument("--port", type=int, default=None, help="public port (default: app.port, 8080)")
    parser.add_argument("--level", default="easy", help="simulated cell: heap level (easy, medium, hard)")
    parser.add_argument("--seed", type=int, default=0, help="simulated cell: heap seed")
    parser.add_argument("--token", default=None, help="start-up token (default: a random one)")


def run(args: argparse.Namespace, replay: str | None = None) -> int:
    from app.server import DashboardServer, build_cell
    from pipeline.run import Pipeline

    cfg = load_config(args.config)
    host = args.host or cfg.app.host
    port = cfg.app.port if args.port is None else args.port
    sim_kwargs = {"level": args.level, "seed": args.seed} if cfg.robot.backend == "sim" else {}
    cell = build_cell(cfg, replay=replay, **sim_kwargs)
    pipeline = Pipeline(cfg)
    # Taught before the controller starts: its first frames must not be classified by an empty store.
    _teach_untaught_sim_classifier(cfg, pipeline.classifier, replay)
    server = DashboardServer(cfg, cell, host=host, port=port, token=args.token, pipeline=pipeline)
    print(f"Seg2Grasp dashboard: {server.login_link}", flush=True)
    try:
        server.serve_forever()
    finally:
        server.close()
    return 0


def _teach_untaught_sim_classifier(cfg: CellConfig, classifier: Classifier, replay: str | None) -> None:
    """On the simulated cell, an exemplar store with no examples is taught once from the simulator's
    seeded teaching heaps (the bench does the same), so the demo's objects get labels instead of
    "unknown". Taught examples persist in `classification.exemplar_file`; operators can teach more."""
    counts = getattr(getattr(classifier, "exemplar", classifier), "counts", None)
    if replay is not None or cfg.camera.backend != "sim" or counts is None or sum(counts().values()) > 0:
        return
    from sim.teaching import teach_from_heaps

    n = teach_from_heaps(cfg, classifier)
    print(f"taught the classifier {n} examples from the simulated teaching heaps", flush=True)
