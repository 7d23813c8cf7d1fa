"""Browser-facing guards: who may reach the API through an operator's browser.

A browser on the operator's machine will send requests to `127.0.0.1:8000` on behalf of any page
it shows. Three checks, in one ASGI middleware in front of every route (REST, websockets, the
proxied 3D view, whatever is added later), keep other pages out:

- **Host** must be a name this server answers to: loopback names, an IP literal (a page cannot
  rebind an address, only a name), this machine's host name, `server.host`, or one of
  `server.allowed_hosts`. A DNS-rebinding page arrives with its own name in `Host` and gets 400.
- **Origin**, when the browser sends one (it always does on websockets and on every non-GET
  request), must be this server's own origin (scheme + the validated Host) or one of
  `server.allowed_origins`; otherwise 403 (websocket: refused before the handshake completes).
  Non-browser clients (curl, scripts, rosbridge-style tools) send no Origin and are judged by the
  token rules alone.
- **Content-Type**: a state-changing request (POST/PUT/PATCH/DELETE under `/api/`) must declare
  `application/json`; anything else is 415. Form and `text/plain` bodies are what a cross-site
  page can send without a CORS preflight, so none of them reaches a handler.

Stopping is the exception: `POST /api/v1/stop` and `POST /api/v1/estop` pass whatever their Origin
and body (a stop can only make the robot safer; an e-stop from any page still latches).
"""

from __future__ import annotations

import dataclasses
import ipaddress
import json
import socket
from typing import Iterable
from urllib.parse import urlsplit

from starlette.types import ASGIApp, Receive, Scope, Send

STATE_CHANGING = frozenset({"POST", "PUT", "PATCH", "DELETE"})
ALWAYS_OPEN_PATHS = frozenset({"/api/v1/stop", "/api/v1/estop"})
_ROBOT_PREFIX = "/api/v1/robots/"


def single_robot_path(path: str) -> str:
    """/api/v1/robots/NAME/rest → /api/v1/rest: a fleet robot's route, named as its default-robot
    twin is in the open-path rules (here and `server.auth`); any other path as it is."""
    if path.startswith(_ROBOT_PREFIX):
        name, _, rest = path[len(_ROBOT_PREFIX):].partition("/")
        if name and rest:
            return "/api/v1/" + rest
    return path


_DEFAULT_PORTS = {"http": 80, "https": 443, "ws": 80, "wss": 443}


def _split_host(host: str) -> tuple[str, int | None]:
    """`name[:port]` or `[v6]:port` → (lower-case name without brackets, port or None)."""
    parsed = urlsplit("//" + host)
    try:
        port = parsed.port
    except ValueError as exc:
        raise ValueError(f"bad port in {host!r}") from exc
    name = parsed.hostname
    if not name:
        raise ValueError(f"no host name in {host!r}")
    return name.lower(), port


def _is_ip_literal(name: str) -> bool:
    try:
        ipaddress.ip_address(name)
    except ValueError:
        return False
    return True


def _normal_origin(origin: str) -> tuple[str, str, int] | None:
    """An Origin / URL → (scheme, host, port) with the scheme's default port filled in."""
    parsed = urlsplit(origin.strip())
    scheme = parsed.scheme.lower()
    if scheme not in _DEFAULT_PORTS or not parsed.hostname:
        return None
    try:
        port = parsed.port or _DEFAULT_PORTS[scheme]
    except ValueError:
        return None
    return scheme, parsed.hostname.lower(), port


@dataclasses.dataclass(frozen=True)
class BrowserGuard:
    """What the middleware accepts; built once from the server config."""

    allowed_hosts: frozenset[str]  # exact lower-case names, or "*.suffix" patterns
    allowed_origins: frozenset[tuple[str, str, int]]

    @classmethod
    def from_config(cls, bind_host: str, allowed_hosts: Iterable[str] = (), allowed_origins: Iterable[str] = ()) -> "BrowserGuard":
        names = {"localhost", "*.localhost"}
        names.update(h.lower() for h in allowed_hosts)
        if bind_host and not _is_ip_literal(bind_host):
            names.add(bind_host.lower())
        hostname = socket.gethostname().lower()  # a name only this machine's own resolver gives out
        if hostname:
            names.update({hostname, f"{hostname}.local"})
        origins = set()
        for origin in allowed_origins:
            normal = _normal_origin(origin)
            if normal is None:
                raise ValueError(f"server.allowed_origins: {origin!r} is not an http(s) origin")
            origins.add(normal)
        return cls(frozenset(names), frozenset(origins))

    def host_allowed(self, host_header: str | None) -> bool:
        if not host_header:
            return False
        try:
            name, _ = _split_host(host_header)
        except ValueError:
            return False
        if _is_ip_literal(name) or name in self.allowed_hosts:
            return True
        return any(p.startswith("*.") and name.endswith(p[1:]) for p in self.allowed_hosts)

    def origin_allowed(self, origin: str, scheme: str, host_header: str) -> bool:
        """`origin` is the browser's Origin header; `scheme`/`host_header` say where it was sent."""
        normal = _normal_origin(origin)
        if normal is None:  # "null" (sandboxed frames, file://) and anything unparseable
            return False
        if normal in self.allowed_origins:
            return True
        own_scheme = {"ws": "http", "wss": "https"}.get(scheme, scheme)
        try:
            name, port = _split_host(host_header)
        except ValueError:
            return False
        return normal == (own_scheme, name, port or _DEFAULT_PORTS[own_scheme])


def _is_json(content_type: str) -> bool:
    media = content_type.split(";", 1)[0].strip().lower()
    return media == "application/json" or (media.startswith("application/") and media.endswith("+json"))


class BrowserGuardMiddleware:
    """Pure ASGI (HTTP and websocket alike), so no route can be added without it."""

    def __init__(self, app: ASGIApp, guard: BrowserGuard) -> None:
        self.app = app
        self.guard = guard

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        headers = {k.decode("latin-1"): v.decode("latin-1") for k, v in scope.get("headers", [])}
        refusal = self._refusal(scope, headers)
        if refusal is None:
            await self.app(scope, receive, send)
        elif scope["type"] == "websocket":
            await _refuse_websocket(receive, send, refusal)
        else:
            await _refuse_http(send, *refusal)

    def _refusal(self, scope: Scope, headers: dict[str, str]) -> tuple[int, str] | None:
        host = headers.get("host")
        if not self.guard.host_allowed(host):
            return 400, (f"Host {host!r} is not a name this server answers to; add it to server.allowed_hosts "
                         "if you reach the server by that name")
        path = scope.get("path", "")
        is_ws = scope["type"] == "websocket"
        method = scope.get("method", "GET")
        if not is_ws and (method not in STATE_CHANGING or single_robot_path(path) in ALWAYS_OPEN_PATHS):
            return None
        origin = headers.get("origin")
        if origin is not None and not self.guard.origin_allowed(origin, scope.get("scheme", "http"), host or ""):
            return 403, (f"Origin {origin!r} may not control this server (same origin or server.allowed_origins "
                         "only)")
        if not is_ws and path.startswith("/api/") and not _is_json(headers.get("content-type", "")):
            return 415, "state-changing requests take a JSON body: send Content-Type: application/json"
        return None


async def _refuse_http(send: Send, status_code: int, message: str) -> None:
    body = json.dumps({"detail": message}).encode()
    await send({"type": "http.response.start", "status": status_code,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]})
    await send({"type": "http.response.body", "body": body})


async def _refuse_websocket(receive: Receive, send: Send, refusal: tuple[int, str]) -> None:
    """Refuse before accepting: the browser sees a failed handshake (HTTP 403), nothing else."""
    message = await receive()
    if message["type"] != "websocket.connect":
        return
    status_code, detail = refusal
    body = json.dumps({"detail": detail}).encode()
    try:  # the websocket denial response extension (uvicorn supports it) carries the status
        await send({"type": "websocket.http.response.start", "status": status_code,
                    "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]})
        await send({"type": "websocket.http.response.body", "body": body})
    except RuntimeError:
        await send({"type": "websocket.close", "code": 1008, "reason": detail[:120]})


def is_loopback_client(connection) -> bool:
    """The peer of a request or websocket (`starlette.requests.HTTPConnection`) is on this machine's
    loopback (127.0.0.0/8, ::1): a browser on the server's own machine."""
    client = connection.client
    try:
        return client is not None and ipaddress.ip_address(client.host).is_loopback
    except ValueError:  # not an address (a test client's name)
        return False
