"""Every page's headers (`server.page_policy`): who may frame it and what it may run.

The routes are enumerated from the app, so a page added later is checked without being named
here; the browser test (test_framing_browser.py) shows Chromium obeying these headers.
"""

from __future__ import annotations

import re

import pytest
from starlette.routing import Route

from rf.config import parse_config
from server.app import create_app
from server.auth import AuthPolicy
from server.page_policy import inline_hashes, sha256_source
from server.runtime import Runtime
from server.viewer.client_page import VISER_CLIENT, client_page, unpack_client
from support import app_routes, local_test_client
from test_server_api import REPO, SIM_CONFIG

# Pages reached only by a path with parameters, or whose files live under /static.
EXTRA_PAGES = ["/static/index.html", "/static/xr/index.html", "/static/docs/index.html"]


@pytest.fixture(scope="module")
def client():
    runtime = Runtime(parse_config(SIM_CONFIG, REPO / "configs"), with_viewer=False)
    app = create_app(runtime, AuthPolicy(None, loopback=True), manage_runtime=False)
    with local_test_client(app) as c:
        yield c


def directives(csp: str) -> dict[str, list[str]]:
    return {parts[0]: parts[1:] for d in csp.split(";") if (parts := d.split())}


def html_pages(client) -> list[str]:
    paths = [path for path, r in app_routes(client.app.routes)
             if isinstance(r, Route) and "GET" in (r.methods or ()) and "{" not in path]
    pages = [p for p in paths + EXTRA_PAGES
             if client.get(p).headers.get("content-type", "").startswith("text/html")]
    assert {"/", "/xr/", "/docs", "/viewer/"} <= set(pages), pages
    return pages


def test_every_page_refuses_foreign_framing_and_foreign_scripts(client) -> None:
    for path in html_pages(client):
        r = client.get(path)
        policy = directives(r.headers["content-security-policy"])
        assert policy["script-src"][0] == "'self'" and "'unsafe-inline'" not in policy["script-src"], path
        assert policy["object-src"] == ["'none'"] and policy["base-uri"] == ["'none'"], path
        if path == "/viewer/":  # the console's frame: this origin and its other loopback name only
            assert policy["frame-ancestors"] == ["'self'", "http://localhost"], policy
            assert "x-frame-options" not in r.headers
        else:
            assert policy["frame-ancestors"] == ["'none'"], path
            assert r.headers["x-frame-options"] == "DENY", path
        assert r.headers["x-content-type-options"] == "nosniff"


def test_the_console_frames_only_its_own_view(client) -> None:
    policy = directives(client.get("/").headers["content-security-policy"])
    assert policy["frame-src"] == ["'self'", "http://localhost"]
    via_localhost = client.get("/", headers={"Host": "localhost:8000"})
    assert directives(via_localhost.headers["content-security-policy"])["frame-src"] == ["'self'", "http://127.0.0.1:8000"]


def test_json_and_refusals_are_not_framable_either(client) -> None:
    for r in (client.get("/api/v1/state"), client.get("/api/v1/state", headers={"Host": "evil.example"})):
        assert r.headers["x-frame-options"] == "DENY" and r.headers["x-content-type-options"] == "nosniff"


def test_docs_load_swagger_ui_from_this_server_only(client) -> None:
    page = client.get("/docs").text
    sources = re.findall(r'(?:src|href)="([^"]+)"', page)
    assert sources and all(s.startswith("/") for s in sources), sources  # no CDN
    assert inline_hashes(page) == ([], [])  # no inline script or style
    for asset in ("/docs/docs.js", "/docs/docs.css"):
        r = client.get(asset)
        assert r.status_code == 200 and len(r.content) > 10_000, asset
    assert "SwaggerUIBundle" in client.get("/docs/docs.js").text or "swagger" in client.get("/docs/docs.js").text.lower()
    assert client.get("/docs/other.js").status_code == 422
    assert client.get("/redoc").status_code == 404  # ReDoc would load from a CDN


def test_inline_hashes_are_the_blocks_sha256() -> None:
    scripts, styles = inline_hashes('<script src="/a.js"></script><script>run()</script><STYLE>b{}</STYLE>')
    assert scripts == [sha256_source(b"run()")] and styles == [sha256_source(b"b{}")]


def test_viser_client_unpacks_to_the_app_its_loader_inserts() -> None:
    css, js = unpack_client(VISER_CLIENT.read_text())
    assert b"ViewerCameraMessage" in js and b"{" in css
    assert sha256_source(js) in client_page().script_hashes
    with pytest.raises(ValueError):
        unpack_client("<html><script>nothing packed</script></html>")
