"""`rf serve --config PATH [--host H] [--port P]`: the operator console, the 3D view and the control API."""

from __future__ import annotations

import argparse
import logging
import sys
import urllib.parse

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
    app = create_app(runtime, auth)
    host, port = config.server.host, config.server.port
    # As Jupyter does: the printed link carries the token once; the page keeps it in a cookie.
    token = config.server.resolved_token()
    link = f"http://{host}:{port}/" + (f"?token={urllib.parse.quote(token)}" if token else "")
    log.info("console at %s  (API docs at /docs)", link)
    uvicorn.run(app, host=host, port=port, log_level="warning", ws_ping_interval=config.server.ws_ping_interval_s,
                ws_ping_timeout=config.server.ws_ping_timeout_s)
    return 0


def register(sub: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    """Add `rf serve` to the `rf` parser."""
    p = sub.add_parser("serve", help="serve the operator console, the 3D view and the control API")
    p.add_argument("--config", required=True, help="app config YAML (e.g. configs/sim_maze.yaml)")
    p.add_argument("--host", default=None, help="address to listen on (default: the config's, 127.0.0.1)")
    p.add_argument("--port", type=int, default=None, help="console/API port (default: the config's, 8000)")
    p.add_argument("--viser-port", type=int, default=None,
                   help="viser's loopback port behind /viewer/ws (default: the config's, 0 = any free port)")
    p.set_defaults(func=serve)
