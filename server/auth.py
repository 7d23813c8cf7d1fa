"""Who may drive and watch: on loopback everyone on this machine; beyond it only holders of the token.

With a token configured (config `server.token` or env `RF_TOKEN`) it guards everything: every
route, page and websocket (`TokenGateMiddleware`, in front of all of them, so a route added later
is guarded without thinking of it), except what can only make the robot safer: `POST
/api/v1/stop`, `POST /api/v1/estop` and the teleop websocket's stop and e-stop messages (the socket
itself opens without the token, and does nothing else for such a client), and the login link
`GET /?token=…`. A robot's camera shows people and places: watching needs the token too, unless
`server.open_viewing: true` opts into read-only viewing (GET routes, the live-points and 3D-view
websockets, the teleop socket's telemetry) without it; anything that changes state still needs it.
A client presents it as
- `Authorization: Bearer <token>` (REST; FastAPI's `HTTPBearer`, so OpenAPI and Swagger show it),
- the `rf_token` cookie, which `GET /?token=<token>` sets (HttpOnly, SameSite=Strict) and then
  redirects to the clean URL — the link printed at start-up, as Jupyter does it; the console's
  fetches and websockets (the teleop stream, the proxied 3D view) then carry it on their own,
- or `?token=` on a websocket, for non-browser clients that cannot set headers.
Compared as bytes with `hmac.compare_digest`; never logged.

No token by default on loopback: the browser guards (`server.security`) already keep other pages
and rebound host names out, and a process of the same user could open the robot's serial port or
rosbridge directly anyway. On a shared machine set a token: it then applies on loopback too.
"""

from __future__ import annotations

import hmac
import json
import urllib.parse

from fastapi import Depends, HTTPException, Request, WebSocket, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from starlette.types import ASGIApp, Receive, Scope, Send

from server.security import single_robot_path

COOKIE = "rf_token"
bearer_scheme = HTTPBearer(
    auto_error=False,
    description="the server token (server.token / RF_TOKEN); needed beyond loopback or wherever one is set",
)


class AuthPolicy:
    def __init__(self, token: str | None, loopback: bool) -> None:
        if not loopback and not token:
            raise ValueError(
                "refusing to listen beyond loopback without a token: set server.token or RF_TOKEN"
            )
        self._token = token or None
        self.required = self._token is not None

    def __repr__(self) -> str:  # never show the token
        return f"AuthPolicy(required={self.required})"

    def check(self, presented: str | None) -> bool:
        if not self.required:
            return True
        if presented is None:
            return False
        return hmac.compare_digest(presented.encode(), self._token.encode())  # type: ignore[union-attr]


def require_token(
    request: Request, credentials: HTTPAuthorizationCredentials | None = Depends(bearer_scheme)
) -> None:
    """FastAPI dependency for the routes that move the robot or change shared state."""
    policy: AuthPolicy = request.app.state.auth
    presented = credentials.credentials if credentials is not None else request.cookies.get(COOKIE)
    if not policy.check(presented):
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "a valid token is required for this action (Authorization: Bearer <token>)",
            headers={"WWW-Authenticate": "Bearer"},
        )


def websocket_authorised(websocket: WebSocket) -> bool:
    policy: AuthPolicy = websocket.app.state.auth
    return policy.check(presented_token(websocket.scope))


def presented_token(scope: Scope) -> str | None:
    """The token a request or websocket presents: `Authorization: Bearer`, the cookie, or (websockets
    only, for clients that cannot set headers) `?token=`."""
    headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])}
    scheme, _, credentials = headers.get("authorization", "").partition(" ")
    if scheme.lower() == "bearer" and credentials.strip():
        return credentials.strip()
    for part in headers.get("cookie", "").split(";"):
        name, _, value = part.strip().partition("=")
        if name == COOKIE and value:
            return urllib.parse.unquote(value)
    if scope["type"] == "websocket":
        query = urllib.parse.parse_qs(scope.get("query_string", b"").decode("latin-1"))
        if query.get("token"):
            return query["token"][0]
    return None


# Open without the token, whatever the policy: stopping only makes the robot safer.
OPEN_WITHOUT_TOKEN = frozenset({("POST", "/api/v1/stop"), ("POST", "/api/v1/estop")})
# Opens without the token; the route itself serves such a client only stop and e-stop (and, with
# open viewing, the telemetry).
TELEOP_SOCKET = "/api/v1/teleop"
READ_ONLY_METHODS = frozenset({"GET", "HEAD"})


class TokenGateMiddleware:
    """Pure ASGI: with a token configured, a request or websocket without it is refused (401) unless
    it is one of the exceptions above. The routes' own `require_token` stays (and documents the
    scheme in OpenAPI)."""

    def __init__(self, app: ASGIApp, policy: AuthPolicy, open_viewing: bool) -> None:
        self.app = app
        self.policy = policy
        self.open_viewing = open_viewing

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket") or self._passes(scope):
            await self.app(scope, receive, send)
            return
        detail = ("a valid token is required (Authorization: Bearer <token>, or open the link `rf serve` printed, "
                  "/?token=…)")
        body = json.dumps({"detail": detail}).encode()
        start = {"status": 401, "headers": [(b"content-type", b"application/json"),
                                            (b"content-length", str(len(body)).encode()),
                                            (b"www-authenticate", b"Bearer")]}
        if scope["type"] == "http":
            await send({"type": "http.response.start", **start})
            await send({"type": "http.response.body", "body": body})
            return
        if (await receive())["type"] != "websocket.connect":
            return
        try:  # the websocket denial response extension (uvicorn supports it) carries the status
            await send({"type": "websocket.http.response.start", **start})
            await send({"type": "websocket.http.response.body", "body": body})
        except RuntimeError:
            await send({"type": "websocket.close", "code": 1008, "reason": "a valid token is required"})

    def _passes(self, scope: Scope) -> bool:
        if not self.policy.required or self.policy.check(presented_token(scope)):
            return True
        path = single_robot_path(scope.get("path", ""))
        if scope["type"] == "websocket":
            return path == TELEOP_SOCKET or self.open_viewing
        method = scope.get("method", "GET")
        if (method, path) in OPEN_WITHOUT_TOKEN:
            return True
        query = urllib.parse.parse_qs(scope.get("query_string", b"").decode("latin-1"))
        if path == "/" and method in READ_ONLY_METHODS and "token" in query:
            return True  # the login link: it sets the cookie only for the right token, then redirects
        return self.open_viewing and method in READ_ONLY_METHODS
