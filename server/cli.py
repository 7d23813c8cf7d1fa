"""`rf serve --config PATH [--host H] [--port P] [--tls | --cert C --key K]`: the operator console, the
WebXR page, the 3D view and the control API."""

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
    host, port = config.server.host, config.server.port
    try:
        tls = _tls_files(args, host)
    except ValueError as exc:
        print(f"rf serve: {exc}", file=sys.stderr)
        return 2
    runtime = Runtime(config)
    app = create_app(runtime, auth)
    scheme = "https" if tls else "http"
    log.info("console at %s://%s:%d/, headset page at /xr/  (API docs at /docs; 3D view on port %d)", scheme,
             host, port, config.server.viser_port)
    ssl = {"ssl_certfile": str(tls[0]), "ssl_keyfile": str(tls[1])} if tls else {}
    uvicorn.run(app, host=host, port=port, log_level="warning", ws_ping_interval=5.0, ws_ping_timeout=5.0, **ssl)
    return 0


def _tls_files(args: argparse.Namespace, host: str) -> tuple[pathlib.Path, pathlib.Path] | None:
    """(cert, key) paths to serve HTTPS with, or None for plain HTTP; ValueError naming a bad option."""
    if (args.cert is None) != (args.key is None):
        raise ValueError("--cert and --key go together")
    if args.cert is not None:
        for path in (args.cert, args.key):
            if not pathlib.Path(path).is_file():
                raise ValueError(f"no such file: {path}")
        return pathlib.Path(args.cert), pathlib.Path(args.key)
    if not args.tls:
        return None
    from server.tls import ensure_self_signed

    cert, key = ensure_self_signed(host, pathlib.Path(args.tls_dir) if args.tls_dir else None)
    log.info("TLS: self-signed certificate %s (accept it once in the headset's browser)", cert)
    return cert, key


def register(sub: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    """Add `rf serve` to the `rf` parser."""
    p = sub.add_parser("serve", help="serve the operator console, the 3D view and the control API")
    p.add_argument("--config", required=True, help="app config YAML (e.g. configs/sim_maze.yaml)")
    p.add_argument("--host", default=None, help="address to listen on (default: the config's, 127.0.0.1)")
    p.add_argument("--port", type=int, default=None, help="console/API port (default: the config's, 8000)")
    p.add_argument("--viser-port", type=int, default=None, help="3D view port (default: the config's, 8080)")
    p.add_argument("--tls", action="store_true",
                   help="serve HTTPS/WSS with a self-signed certificate generated once and kept (WebXR needs a secure context)")
    p.add_argument("--tls-dir", default=None, help="where --tls keeps its certificate (default ~/.local/share/reality-fusion/tls)")
    p.add_argument("--cert", default=None, help="PEM certificate to serve HTTPS with (with --key)")
    p.add_argument("--key", default=None, help="PEM private key of --cert")
    p.set_defaults(func=serve)
