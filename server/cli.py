"""`rf serve --config PATH [--host H] [--port P]`: the operator console, the 3D view and the control API."""

from __future__ import annotations

import argparse
import logging
import pathlib
import sys

log = logging.getLogger(__name__)


def serve(args: argparse.Namespace) -> int:
    import uvicorn

    from rf.config import ConfigError, load_config
    from server.app import create_app
    from server.auth import AuthPolicy
    from server.runtime import Runtime

    overrides: dict = {"server": {}}
    if args.host is not None:
        overrides["server"]["host"] = args.host
    if args.port is not None:
        overrides["server"]["port"] = args.port
    if args.viser_port is not None:
        overrides["server"]["viser_port"] = args.viser_port
    overrides["record"] = {}
    record_dir, foxglove_port, study = (getattr(args, k, None) for k in ("record", "foxglove", "study"))
    if record_dir is not None:
        overrides["record"].update(dir=str(pathlib.Path(record_dir).resolve()), on_start=True)
    if foxglove_port is not None:
        overrides["record"]["foxglove_port"] = foxglove_port
    try:
        config = load_config(args.config, overrides)
    except ConfigError as exc:
        print(f"rf serve: {exc}", file=sys.stderr)
        return 2
    try:
        auth = AuthPolicy(config.server.resolved_token(), config.server.loopback)
    except ValueError as exc:
        print(f"rf serve: {exc}", file=sys.stderr)
        return 2
    runtime = Runtime(config)
    if study is not None:
        from rf.study.design import StudyError, load_study
        from server.study import StudyRunner

        try:
            runtime.study = StudyRunner(runtime, load_study(study))
        except StudyError as exc:
            print(f"rf serve: {exc}", file=sys.stderr)
            return 2
    app = create_app(runtime, auth)
    host, port = config.server.host, config.server.port
    log.info("console at http://%s:%d/  (API docs at /docs; 3D view on port %d)", host, port,
             config.server.viser_port)
    uvicorn.run(app, host=host, port=port, log_level="warning", ws_ping_interval=5.0, ws_ping_timeout=5.0)
    return 0


def register(sub: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    """Add `rf serve` to the `rf` parser."""
    p = sub.add_parser("serve", help="serve the operator console, the 3D view and the control API")
    p.add_argument("--config", required=True, help="app config YAML (e.g. configs/sim_maze.yaml)")
    p.add_argument("--host", default=None, help="address to listen on (default: the config's, 127.0.0.1)")
    p.add_argument("--port", type=int, default=None, help="console/API port (default: the config's, 8000)")
    p.add_argument("--viser-port", type=int, default=None, help="3D view port (default: the config's, 8080)")
    p.add_argument("--study", default=None, metavar="STUDY.yaml", help="run this study (e.g. configs/study_paper.yaml)")
    p.add_argument("--foxglove", type=int, nargs="?", const=8765, default=None, metavar="PORT",
                   help="serve the session live to Foxglove on ws://127.0.0.1:PORT (default 8765)")
    p.add_argument("--record", default=None, metavar="DIR", help="record the session as MCAP into DIR")
    p.set_defaults(func=serve)
