"""`seg2grasp serve`: run the operator dashboard.

    seg2grasp serve                                  # simulated cell, weight-free pipeline, 127.0.0.1:8080
    seg2grasp serve --config cell.toml --port 8090   # the backends the cell file names
    seg2grasp serve --host 0.0.0.0 --tls-cert cert.pem --tls-key key.pem   # other machines: HTTPS only
    SEG2GRASP_TOKEN_FILE=~/.cell-token seg2grasp serve                     # a fixed token for scripts
    seg2grasp serve --config fake-ur.toml --dry-run  # a real arm (or the emulator) with the simulated camera

A real arm (`robot.backend = "ur5e"`) acts only on what a live camera sees: with the simulated camera, a
recording or a RealSense playback file the server refuses to start, unless `--dry-run` says that the arm is
the `seg2grasp fake-ur` emulator or is to move without a part (it then prints DRY RUN and runs).

Prints the login link `http://HOST:PORT/?token=...`: it signs a browser in as integrator once (then the
link is spent) until the token expires (`app.token_ttl_s`, 12 h); the same token works for scripts as
`Authorization: Bearer <token>`. The token is random per start unless one is given: `--token-file FILE`
(or `SEG2GRASP_TOKEN_FILE`) or the `SEG2GRASP_TOKEN` environment variable; `--token` works too but shows
in `ps`. Listening beyond loopback without TLS prints a warning. Ctrl-C stops the dashboard, the arm and
the devices.
"""

from __future__ import annotations

import argparse
import os
import sys

from core.config import CellConfig, load_config
from core.errors import UserError
from core.files import read_text
from pipeline.classify import Classifier

TOKEN_ENV, TOKEN_FILE_ENV = "SEG2GRASP_TOKEN", "SEG2GRASP_TOKEN_FILE"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", help="cell file (default: the simulated cell with built-in defaults)")
    parser.add_argument("--host", default=None, help="address to listen on (default: app.host, 127.0.0.1)")
    parser.add_argument("--port", type=int, default=None, help="public port (default: app.port, 8080)")
    parser.add_argument("--level", default="easy", help="simulated cell: heap level (easy, medium, hard)")
    parser.add_argument("--seed", type=int, default=0, help="simulated cell: heap seed")
    parser.add_argument(
        "--token-file",
        default=None,
        help=f"read the start-up token from this file's first line (or ${TOKEN_FILE_ENV}; ${TOKEN_ENV} "
        "holds the token itself; default: a random one)",
    )
    parser.add_argument(
        "--token", default=None, help="the start-up token (visible in `ps`: prefer --token-file)"
    )
    parser.add_argument(
        "--tls-cert", default=None, help="serve HTTPS with this PEM certificate (with --tls-key)"
    )
    parser.add_argument("--tls-key", default=None, help="the PEM private key of --tls-cert")
    parser.add_argument(
        "--dry-run",
        action="store_true",
        help="allow a real arm with a camera that does not see its bin (simulated, replayed, played "
        "back): the arm is the fake-ur emulator, or moves without a part",
    )


def start_up_token(args: argparse.Namespace) -> str | None:
    """The token given by --token, --token-file, $SEG2GRASP_TOKEN_FILE or $SEG2GRASP_TOKEN (in that
    order), or None for a random one. Raises UserError for an unreadable or empty file."""
    if args.token is not None:
        print(
            "warning: --token shows in `ps` to every user of this machine: use --token-file", file=sys.stderr
        )
        return args.token
    path = args.token_file or os.environ.get(TOKEN_FILE_ENV)
    if path:
        lines = read_text(path, 4096, UserError, "token file").splitlines()
        token = lines[0].strip() if lines else ""
        if not token:
            raise UserError(f"{path}: the token file's first line is empty")
        return token
    return os.environ.get(TOKEN_ENV) or None


def run(args: argparse.Namespace, replay: str | None = None) -> int:
    from app.auth import Auth
    from app.server import DashboardServer, build_cell, check_tls, plain_http_beyond_loopback
    from pipeline.run import Pipeline

    cfg = load_config(args.config)
    token = start_up_token(args)
    check_tls(args.tls_cert, args.tls_key)  # bad input fails before the cell is built
    Auth.check(cfg.app, token)
    dry_run = _check_the_arm_sees_its_bin(cfg, replay, args.dry_run)
    host = args.host or cfg.app.host
    port = cfg.app.port if args.port is None else args.port
    sim_kwargs = {"level": args.level, "seed": args.seed} if cfg.robot.backend == "sim" else {}
    cell = build_cell(cfg, replay=replay, **sim_kwargs)
    pipeline = Pipeline(cfg)
    # Taught before the controller starts: its first frames must not be classified by an empty store.
    _teach_untaught_sim_classifier(cfg, pipeline.classifier, replay)
    server = DashboardServer(
        cfg,
        cell,
        host=host,
        port=port,
        token=token,
        pipeline=pipeline,
        tls_cert=args.tls_cert,
        tls_key=args.tls_key,
        config_path=args.config,
    )
    if plain_http_beyond_loopback(host, server.tls):
        print(
            f"warning: serving plain HTTP on {host}: passwords, session cookies and the token cross "
            "the network unencrypted; use --tls-cert and --tls-key",
            file=sys.stderr,
            flush=True,
        )
    if dry_run:
        print(
            f"DRY RUN: the {cfg.robot.backend} arm at {cfg.robot.host} moves on frames of {dry_run}",
            flush=True,
        )
    print(f"Seg2Grasp dashboard: {server.login_link}", flush=True)
    try:
        server.serve_forever()
    finally:
        server.close()
    return 0


def _check_the_arm_sees_its_bin(cfg: CellConfig, replay: str | None, dry_run: bool) -> str:
    """Refuse (UserError, one line) a real arm with a camera that does not see its bin, unless `dry_run`.
    Returns what the arm would act on when that is allowed only as a dry run ("" otherwise)."""
    from robot.devices import camera_source, sees_the_bin

    if cfg.robot.backend == "sim":
        return ""
    if replay is None and sees_the_bin(cfg):
        return ""
    seen = "a recording" if replay is not None else f"camera.backend = {camera_source(cfg)!r}"
    if dry_run:
        return seen
    raise UserError(
        f'robot.backend = "{cfg.robot.backend}" with {seen}: the real arm would act on frames that are not '
        "its bin. Use a live camera (camera.backend realsense, orbbec or azure-kinect), or pass --dry-run "
        "when the arm is the fake-ur emulator or is to move without a part"
    )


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
