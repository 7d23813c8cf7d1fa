"""`rf serve [--config PATH] [--host H] [--port P] [--tls | --cert C --key K]`: the operator console,
the WebXR page, the 3D view and the control API.

Without `--config` it serves the shipped simulated maze (configs/sim_maze.yaml). Everything a
user can get wrong (the config, the token, the TLS files, the HTTP port, the scene file) is checked
before the console is announced; each failure is one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import errno
import logging
import os
import pathlib
import socket
import sys
import urllib.parse

log = logging.getLogger(__name__)


def _listen(host: str, port: int) -> socket.socket:
    """The HTTP socket, bound now so that a port in use is reported before anything else starts."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    return socket.create_server((host, port), family=family)


def serve(args: argparse.Namespace) -> int:
    import uvicorn

    from rf import config_files
    from rf.config import ConfigError, load_config
    from rf.scene.errors import SceneFileError
    from rf.sim.maze import SimConfigError
    from server.app import uvicorn_config
    from server.lan import reachable_hosts
    from server.auth import AuthPolicy
    from server.fleet import Fleet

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
    config_path = args.config if args.config is not None else config_files.packaged(config_files.DEFAULT_APP_CONFIG)
    try:
        config = load_config(config_path, overrides)
        auth = AuthPolicy(config.server.resolved_token(), config.server.loopback)
    except (ConfigError, ValueError) as exc:
        print(f"rf serve: {exc}", file=sys.stderr)
        return 2
    host = config.server.host
    try:
        tls = _tls_files(args, host)
    except ValueError as exc:
        print(f"rf serve: {exc}", file=sys.stderr)
        return 2
    try:
        sock = _listen(host, config.server.port)
    except OSError as exc:
        why = os.strerror(exc.errno) if exc.errno else str(exc)
        hint = "; serve on another with --port (make run PORT=8001)" if exc.errno == errno.EADDRINUSE else ""
        print(f"rf serve: cannot listen on {host}:{config.server.port}: {why}{hint}", file=sys.stderr)
        return 2
    try:
        fleet = Fleet.from_config(config)  # one robot, or each of `robots:`
        fleet.load_scene()
        runtime = fleet.default
    except (SceneFileError, SimConfigError, ConfigError) as exc:
        sock.close()
        print(f"rf serve: {exc}", file=sys.stderr)
        return 2
    if study is not None:
        from rf.study.design import StudyError, load_study
        from server.study import StudyRunner

        try:
            runtime.study = StudyRunner(runtime, load_study(study, getattr(args, "results", None)))
        except StudyError as exc:
            sock.close()
            print(f"rf serve: {exc}", file=sys.stderr)
            return 2
    port = sock.getsockname()[1]  # the one bound (port 0: the kernel's choice)
    log.info("serving %s", config_path)
    scheme = "https" if tls else "http"
    bases = [f"{scheme}://{name}:{port}/" for name in reachable_hosts(host)]
    log.info("console at %s  (headset page at /xr/, API docs at /docs)", bases[0])
    if config.record.foxglove_port is not None:
        log.info("Foxglove: Open connection → Foxglove WebSocket → %s%sapi/v1/foxglove%s",
                 "wss" if tls else "ws", bases[0][bases[0].index(":"):], "?token=…" if config.server.resolved_token() else "")
    # As Jupyter does, the links printed for the operator carry the token once (the page keeps it);
    # they go to the terminal only, never into the log or the JSON-lines audit file. One console
    # link and one headset link per address this server is reached by.
    token = config.server.resolved_token()
    query = f"?token={urllib.parse.quote(token)}" if token else ""
    for base in bases:
        print(f"rf serve: headset {base}xr/{query}", file=sys.stderr, flush=True)
        print(f"rf serve: console {base}{query}", file=sys.stderr, flush=True)  # the console's link last
    ssl = {"ssl_certfile": str(tls[0]), "ssl_keyfile": str(tls[1])} if tls else {}
    if len(fleet) > 1:
        log.info("robots: %s (the default: %s)", ", ".join(fleet.robots), runtime.name)
    server = uvicorn.Server(uvicorn_config(fleet, auth, log_level="warning", **ssl))
    try:
        server.run(sockets=[sock])
    except KeyboardInterrupt:  # Ctrl-C: uvicorn has shut down and re-raises the signal; a stop, not a crash
        pass
    log.info("stopped")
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
    p.add_argument("--config", default=None,
                   help="app config YAML (default: the shipped simulated maze, configs/sim_maze.yaml)")  # fmt: skip
    p.add_argument("--host", default=None, help="address to listen on (default: the config's, 127.0.0.1)")
    p.add_argument("--port", type=int, default=None, help="console/API port (default: the config's, 8000)")
    p.add_argument("--viser-port", type=int, default=None,
                   help="viser's loopback port behind /viewer/ws (default: the config's, 0 = any free port)")
    p.add_argument("--tls", action="store_true",
                   help="serve HTTPS/WSS with a self-signed certificate generated once and kept (WebXR needs a secure context)")
    p.add_argument("--tls-dir", default=None, help="where --tls keeps its certificate (default ~/.local/share/reality-fusion/tls)")
    p.add_argument("--cert", default=None, help="PEM certificate to serve HTTPS with (with --key)")
    p.add_argument("--key", default=None, help="PEM private key of --cert")
    p.add_argument("--study", default=None, metavar="STUDY.yaml", help="run this study (e.g. configs/study_paper.yaml)")
    p.add_argument("--results", default=None, metavar="DIR",
                   help="the study's results.csv and per-trial recordings (default: the study file's results_dir, "
                   "else ./results/<study name> in the working directory; never inside the installed package)")
    p.add_argument("--foxglove", type=int, nargs="?", const=0, default=None, metavar="PORT",
                   help="serve the session live to Foxglove at ws://HOST:PORT/api/v1/foxglove (the console's "
                        "address and rules); PORT: foxglove-sdk's own loopback port behind it (default: one "
                        "browsers refuse)")
    p.add_argument("--record", default=None, metavar="DIR", help="record the session as MCAP into DIR")
    p.set_defaults(func=serve)
