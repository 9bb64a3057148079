"""`seg2grasp serve`: run the operator dashboard.

    seg2grasp serve                                  # simulated cell, weight-free pipeline, 127.0.0.1:8080
    seg2grasp serve --config cell.toml --port 8090   # the backends the cell file names
    seg2grasp serve --host 0.0.0.0                   # listen on every interface (the login still applies)

Prints the login link `http://HOST:PORT/?token=...` (integrator; the token also works as
`Authorization: Bearer <token>`). Ctrl-C stops the dashboard, the arm and the devices.
"""

from __future__ import annotations

import argparse

from pipeline.config import load_config


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", help="cell file (default: the simulated cell with built-in defaults)")
    parser.add_argument("--host", default=None, help="address to listen on (default: app.host, 127.0.0.1)")
    parser.add_argument("--port", type=int, default=None, help="public port (default: app.port, 8080)")
    parser.add_argument("--level", default="easy", help="simulated cell: heap level (easy, medium, hard)")
    parser.add_argument("--seed", type=int, default=0, help="simulated cell: heap seed")
    parser.add_argument("--token", default=None, help="start-up token (default: a random one)")


def run(args: argparse.Namespace, replay: str | None = None) -> int:
    from app.server import DashboardServer, build_cell

    cfg = load_config(args.config)
    host = args.host or cfg.app.host
    port = cfg.app.port if args.port is None else args.port
    sim_kwargs = {"level": args.level, "seed": args.seed} if cfg.robot.backend == "sim" else {}
    cell = build_cell(cfg, replay=replay, **sim_kwargs)
    server = DashboardServer(cfg, cell, host=host, port=port, token=args.token)
    print(f"Seg2Grasp dashboard: {server.login_link}", flush=True)
    try:
        server.serve_forever()
    finally:
        server.close()
    return 0
