"""`rf serve [--config PATH] [--host H] [--port P]`: the operator console, the 3D view and the control API.

Without `--config` it serves the shipped simulated maze (rf/configs/sim_maze.yaml). Everything a
user can get wrong (the config, the token, the HTTP port, the scene file) is checked before the
console is announced; each failure is one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import logging
import os
import socket
import sys

log = logging.getLogger(__name__)


def _listen(host: str, port: int) -> socket.socket:
    """The HTTP socket, bound now so that a port in use is reported before anything else starts."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    return socket.create_server((host, port), family=family)


def serve(args: argparse.Namespace) -> int:
    import uvicorn

    from rf import configs
    from rf.config import ConfigError, load_config
    from rf.scene.errors import SceneFileError
    from rf.sim.maze import SimConfigError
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
    config_path = args.config if args.config is not None else configs.packaged(configs.DEFAULT_APP_CONFIG)
    try:
        config = load_config(config_path, overrides)
        auth = AuthPolicy(config.server.resolved_token(), config.server.loopback)
    except (ConfigError, ValueError) as exc:
        print(f"rf serve: {exc}", file=sys.stderr)
        return 2
    host = config.server.host
    try:
        sock = _listen(host, config.server.port)
    except OSError as exc:
        print(f"rf serve: cannot listen on {host}:{config.server.port}: {os.strerror(exc.errno) if exc.errno else exc}", file=sys.stderr)
        return 2
    try:
        runtime = Runtime(config)
        runtime.load_scene()
    except (SceneFileError, SimConfigError, ConfigError) as exc:
        sock.close()
        print(f"rf serve: {exc}", file=sys.stderr)
        return 2
    port = sock.getsockname()[1]  # the one bound (port 0: the kernel's choice)
    log.info("serving %s", config_path)
    log.info("console at http://%s:%d/  (API docs at /docs; 3D view on port %d)", host, port,
             config.server.viser_port)
    server = uvicorn.Server(uvicorn.Config(create_app(runtime, auth), log_level="warning",
                                           ws_ping_interval=5.0, ws_ping_timeout=5.0))  # fmt: skip
    server.run(sockets=[sock])
    return 0


def register(sub: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    """Add `rf serve` to the `rf` parser."""
    p = sub.add_parser("serve", help="serve the operator console, the 3D view and the control API")
    p.add_argument("--config", default=None,
                   help="app config YAML (default: the shipped simulated maze, rf/configs/sim_maze.yaml)")  # fmt: skip
    p.add_argument("--host", default=None, help="address to listen on (default: the config's, 127.0.0.1)")
    p.add_argument("--port", type=int, default=None, help="console/API port (default: the config's, 8000)")
    p.add_argument("--viser-port", type=int, default=None, help="3D view port (default: the config's, 8080)")
    p.set_defaults(func=serve)
