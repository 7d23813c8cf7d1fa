"""What a page of this server lets the browser do with it: who may frame it, what it may load.

A page framed by another site, invisible over a decoy, turns the operator's clicks and keys into
the framed console's (clickjacking): its requests are same-origin, so the browser guard passes
them. Every HTML response therefore carries a `Content-Security-Policy` with `frame-ancestors`
and, where no frame is needed, `X-Frame-Options: DENY` (for browsers that ignore the former):

| page | framed by | scripts |
| --- | --- | --- |
| `/` (console) | nobody | this origin; it frames the 3D view from its other loopback name |
| `/viewer/` (viser's client) | this origin and its other loopback name (the console's frame) | this origin, and viser's inline scripts by hash |
| `/xr/`, `/docs`, any other | nobody | this origin (`'wasm-unsafe-eval'` for the XR page's splat sorter) |

Inline `<script>` and `<style>` blocks are allowed by their SHA-256 only (`inline_hashes`), so a
page whose shipped markup has one keeps working and nothing injected runs. `PagePolicyMiddleware`
gives any HTML response that set no policy of its own the strictest one, so a page added later is
covered without thinking of it.
"""

from __future__ import annotations

import base64
import hashlib
import re
from collections.abc import Iterable

from starlette.types import ASGIApp, Message, Receive, Scope, Send

# The console on one loopback name frames the 3D view from the other (a process of its own).
LOOPBACK_PAIR = {"127.0.0.1": "localhost", "localhost": "127.0.0.1"}
_INLINE = re.compile(rb"<(script|style)\b([^>]*)>(.*?)</\1\s*>", re.DOTALL | re.IGNORECASE)


def sha256_source(content: bytes) -> str:
    """The CSP source that allows an inline block of exactly `content` (UTF-8 bytes)."""
    return "'sha256-" + base64.b64encode(hashlib.sha256(content).digest()).decode() + "'"


def inline_hashes(html: str | bytes) -> tuple[list[str], list[str]]:
    """CSP sources (`'sha256-…'`) of the inline `<script>` and `<style>` blocks of `html`:
    (scripts, styles). Scripts with a `src` are not inline and are left out."""
    data = html.encode() if isinstance(html, str) else html
    scripts, styles = [], []
    for match in _INLINE.finditer(data):
        tag, attributes, body = match.group(1).lower(), match.group(2), match.group(3)
        if tag == b"script" and re.search(rb"\bsrc\s*=", attributes, re.IGNORECASE):
            continue
        (scripts if tag == b"script" else styles).append(sha256_source(body))
    return scripts, styles


def content_security_policy(
    frame_ancestors: Iterable[str] = ("'none'",),
    frame_src: Iterable[str] = ("'none'",),
    script_src: Iterable[str] = (),
    style_src: Iterable[str] = (),
    worker_src: Iterable[str] = ("'self'",),
    connect_src: Iterable[str] = (),
) -> str:
    """A page's policy: everything from this origin only, plus the extra sources named."""
    directives = {
        "default-src": ["'self'"],
        "script-src": ["'self'", *script_src],
        "style-src": ["'self'", *style_src],
        "img-src": ["'self'", "data:", "blob:"],
        "connect-src": ["'self'", *connect_src],  # CSP 3: 'self' also matches ws:/wss: to this host and port
        "worker-src": list(worker_src),
        "frame-src": list(frame_src),
        "object-src": ["'none'"],
        "base-uri": ["'none'"],
        "form-action": ["'self'"],
        "frame-ancestors": list(frame_ancestors),
    }
    return "; ".join(f"{name} {' '.join(sources)}" for name, sources in directives.items())


def other_loopback_origin(scheme: str, host: str | None, port: int | None) -> str | None:
    """This server's origin under its other loopback name (127.0.0.1 ↔ localhost), or None
    when reached by any other name."""
    other = LOOPBACK_PAIR.get((host or "").lower())
    if other is None:
        return None
    return f"{scheme}://{other}" + (f":{port}" if port else "")


DEFAULT_PAGE_POLICY = content_security_policy()


class PagePolicyMiddleware:
    """Pure ASGI, in front of every route: an HTML response without a policy of its own gets
    `DEFAULT_PAGE_POLICY`; every response not meant to be framed gets `X-Frame-Options: DENY`;
    every response `X-Content-Type-Options: nosniff` (a JSON body is never run as a script)."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def send_with_policy(message: Message) -> None:
            if message["type"] == "http.response.start":
                message["headers"] = _with_policy(list(message.get("headers", [])))
            await send(message)

        await self.app(scope, receive, send_with_policy)


def _with_policy(headers: list[tuple[bytes, bytes]]) -> list[tuple[bytes, bytes]]:
    names = {name.lower(): value for name, value in headers}
    csp = names.get(b"content-security-policy")
    html = names.get(b"content-type", b"").split(b";")[0].strip().lower() == b"text/html"
    if csp is None and html:
        csp = DEFAULT_PAGE_POLICY.encode()
        headers.append((b"content-security-policy", csp))
    if b"x-frame-options" not in names and not _framable(csp):
        headers.append((b"x-frame-options", b"DENY"))
    if b"x-content-type-options" not in names:
        headers.append((b"x-content-type-options", b"nosniff"))
    return headers


def _framable(csp: bytes | None) -> bool:
    """The policy names ancestors that may frame the page (anything but `'none'`)."""
    if csp is None:
        return False
    for directive in csp.split(b";"):
        parts = directive.split()
        if parts and parts[0].lower() == b"frame-ancestors":
            return parts[1:] != [b"'none'"]
    return False
