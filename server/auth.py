"""Who may drive: on loopback everyone on this machine; beyond it only holders of the token.

The token (config `server.token` or env `RF_TOKEN`) guards driving, the lease, e-stop reset and
changes of the shared view. Pressing the e-stop, stopping and viewing stay open. Clients send it
as `Authorization: Bearer <token>` (REST) or `?token=` (websocket, where browsers cannot set
headers). Compared with `hmac.compare_digest`; never logged.
"""

from __future__ import annotations

import hmac

from fastapi import HTTPException, Request, WebSocket, status


class AuthPolicy:
    def __init__(self, token: str | None, loopback: bool) -> None:
        if not loopback and not token:
            raise ValueError(
                "refusing to listen beyond loopback without a token: set server.token or RF_TOKEN"
            )
        self._token = token if not loopback or token else None
        self.required = self._token is not None

    def __repr__(self) -> str:  # never show the token
        return f"AuthPolicy(required={self.required})"

    def check(self, presented: str | None) -> bool:
        if not self.required:
            return True
        if presented is None:
            return False
        return hmac.compare_digest(presented.encode(), self._token.encode())  # type: ignore[union-attr]


def _bearer(request: Request) -> str | None:
    header = request.headers.get("authorization", "")
    scheme, _, value = header.partition(" ")
    if scheme.lower() == "bearer" and value:
        return value.strip()
    return request.headers.get("x-rf-token")


def require_token(request: Request) -> None:
    """FastAPI dependency for the routes that move the robot or change shared state."""
    policy: AuthPolicy = request.app.state.auth
    if not policy.check(_bearer(request)):
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "a valid token is required for this action (Authorization: Bearer <token>)",
            headers={"WWW-Authenticate": "Bearer"},
        )


def websocket_authorised(websocket: WebSocket) -> bool:
    policy: AuthPolicy = websocket.app.state.auth
    return policy.check(websocket.query_params.get("token"))
