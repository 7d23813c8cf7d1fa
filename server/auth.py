"""Who may drive: on loopback everyone on this machine; beyond it only holders of the token.

The token (config `server.token` or env `RF_TOKEN`) guards driving, the lease, e-stop reset and
changes of shared or per-view state. Pressing the e-stop, stopping and viewing stay open. A client
presents it as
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

from fastapi import Depends, HTTPException, Request, WebSocket, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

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
    return policy.check(websocket.query_params.get("token") or websocket.cookies.get(COOKIE))
