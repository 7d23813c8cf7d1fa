"""The XR page's server side against a real uvicorn server and the simulator: the scene as SPZ
(ETag, 304, 404), the twin meshes, the bundle, and the binary live-points websocket."""

from __future__ import annotations

import asyncio
import json
import pathlib
import time

import numpy as np
import pytest
import websockets
from fastapi.testclient import TestClient

from conftest import require
from rf.config import parse_config
from rf.fusion.cloud_packet import DEFLATED, HEADER, decode_cloud
from rf.fusion.view_budget import LINK_SHARE
from rf.robot.burger_model import BODY_CENTER_X_M
from rf.scene.spz import read_spz
from server.app import create_app
from server.auth import AuthPolicy
from server.runtime import Runtime
from server.threaded import ThreadedServer
from support import wait_for

REPO = pathlib.Path(__file__).resolve().parent.parent
CONFIG = {
    "link": {"type": "sim", "maze": "maze.yaml", "camera": {"width": 96, "height": 54, "rate_hz": 10}},
    "robot": {"start_pose": {"x_m": -1.5, "y_m": 0.7, "yaw_rad": 0.0}},
    "scene": {"maze": {"n_gaussians": 3000, "seed": 0}},
}


@pytest.fixture(scope="module")
def served():
    s = ThreadedServer(Runtime(parse_config(CONFIG, REPO / "configs"), with_viewer=False), AuthPolicy(None, loopback=True))
    yield s
    s.close()


def test_scene_spz_is_the_world_scene_with_an_etag(served, tmp_path) -> None:
    r = served.http.get("/api/v1/scene.spz")
    assert r.status_code == 200 and r.headers["content-type"] == "application/octet-stream"
    etag = r.headers["etag"]
    path = tmp_path / "scene.spz"
    path.write_bytes(r.content)
    scene, served_scene = read_spz(path), served.runtime.scene
    assert scene.count == served_scene.count
    assert np.abs(scene.means - served_scene.means).max() <= 0.5 / 4096 + 1e-6  # world frame, z up
    again = served.http.get("/api/v1/scene.spz", headers={"If-None-Match": etag})
    assert again.status_code == 304 and again.headers["etag"] == etag and not again.content
    other = served.http.get("/api/v1/scene.spz", headers={"If-None-Match": '"something-else"'})
    assert other.status_code == 200 and other.content == r.content


@pytest.mark.parametrize("header", ["*", "W/{etag}", '"other", W/{etag}', '{etag}, "other"'])
def test_scene_spz_if_none_match_star_and_weak_tags_are_304(served, header) -> None:
    etag = served.http.get("/api/v1/scene.spz").headers["etag"]
    r = served.http.get("/api/v1/scene.spz", headers={"If-None-Match": header.format(etag=etag)})
    assert r.status_code == 304 and r.headers["etag"] == etag and not r.content


@pytest.mark.parametrize("header", ['W/"other"', '"other", "more"', ""])
def test_scene_spz_other_tags_get_the_scene(served, header) -> None:
    r = served.http.get("/api/v1/scene.spz", headers={"If-None-Match": header} if header else {})
    assert r.status_code == 200 and len(r.content) > 1000


def test_scene_spz_head_is_the_get_headers_without_a_body(served) -> None:
    get = served.http.get("/api/v1/scene.spz")
    head = served.http.head("/api/v1/scene.spz")
    assert head.status_code == 200 and head.content == b""
    assert head.headers["etag"] == get.headers["etag"]
    assert head.headers["content-length"] == str(len(get.content))
    assert head.headers["content-type"] == "application/octet-stream"
    cached = served.http.head("/api/v1/scene.spz", headers={"If-None-Match": get.headers["etag"]})
    assert cached.status_code == 304


def test_every_operation_has_its_own_openapi_id(served) -> None:
    """GET and HEAD scene.spz were one route for two methods, and so one operation id twice
    (FastAPI warned; OpenAPI clients generate one function per id)."""
    spec = served.http.get("/openapi.json").json()
    ids = [op["operationId"] for path in spec["paths"].values() for op in path.values()]
    assert len(ids) == len(set(ids)), sorted(i for i in ids if ids.count(i) > 1)
    assert spec["paths"]["/api/v1/scene.spz"].keys() >= {"get", "head"}


def test_a_page_beyond_loopback_gets_the_same_scene_at_the_view_budgets_pace(served) -> None:
    on_loopback = served.http.get("/api/v1/scene.spz")
    # 0.1 Mbit/s: paced at 0.125 (over LINK_SHARE), 15.6 kB/s; the ~19 kB scene's second 16 kB
    # chunk is due after ~1 s.
    config = parse_config({**CONFIG, "viewer": {"max_mbps": 0.1}}, REPO / "configs")
    app = create_app(Runtime(config, with_viewer=False), AuthPolicy(None, loopback=True))
    with TestClient(app) as client:  # a peer called "testclient": beyond loopback
        start = time.monotonic()
        remote = client.get("http://127.0.0.1/api/v1/scene.spz")
        elapsed_s = time.monotonic() - start
    assert remote.status_code == 200 and remote.content == on_loopback.content
    assert remote.headers["content-length"] == str(len(on_loopback.content))
    assert remote.headers["etag"] == on_loopback.headers["etag"]
    assert len(remote.content) > 16_384
    assert elapsed_s >= 16_384 / (0.1e6 / 8 / LINK_SHARE) - 0.01


def test_no_scene_is_a_404_that_says_so() -> None:
    config = parse_config({**CONFIG, "scene": {"enabled": False}}, REPO / "configs")
    s = ThreadedServer(Runtime(config, with_viewer=False), AuthPolicy(None, loopback=True))
    try:
        r = s.http.get("/api/v1/scene.spz")
        assert r.status_code == 404 and "no 3DGS scene" in r.json()["detail"]
        assert s.http.get("/api/v1/xr/config").json()["scene"] is False
    finally:
        s.close()


def test_twin_meshes_whole_and_cut(served) -> None:
    twin = served.http.get("/api/v1/robot/twin.json").json()
    full = np.concatenate([np.reshape(m["vertices_m"], (-1, 3)) for m in twin["full"]])
    cut = np.concatenate([np.reshape(m["vertices_m"], (-1, 3)) for m in twin["cut"]])
    assert full[:, 0].max() > 0.09 and cut[:, 0].max() <= BODY_CENTER_X_M + 1e-6
    assert full[:, 2].max() == pytest.approx(0.192, abs=2e-3)  # the Burger is 192 mm tall
    for mesh in twin["full"]:
        assert max(mesh["faces"]) < len(mesh["vertices_m"]) // 3


def test_xr_page_and_bundle_are_served(served) -> None:
    page = served.http.get("/xr/")
    assert page.status_code == 200 and '<script type="module" src="/xr/xr.js">' in page.text
    require("the XR bundle", (REPO / "web" / "xr" / "dist" / "xr.js").is_file(), "make setup (npm ci, npm run build)")
    bundle = served.http.get("/xr/xr.js")
    assert bundle.status_code == 200 and bundle.headers["content-type"].startswith("text/javascript")
    assert "SparkRenderer" in bundle.text


def live_url(served, query: str = "") -> str:
    return served.url.replace("http://", "ws://") + "/api/v1/live/points" + query


def test_live_points_arrive_as_binary_clouds_within_budget(served) -> None:
    wait_for(lambda: served.runtime.frames.last is not None and len(served.runtime.frames.last) > 200, 30,
             "a live cloud")

    async def two(query: str) -> list[bytes]:
        async with websockets.connect(live_url(served, query)) as ws:
            return [await asyncio.wait_for(ws.recv(), 10) for _ in range(2)]

    messages = asyncio.run(two(""))
    points, colors, stamp_s, seq = decode_cloud(messages[-1])
    latest = served.runtime.frames.last
    assert len(points) > 200 and colors.dtype == np.uint8 and stamp_s > 0
    assert seq > decode_cloud(messages[0])[3]  # a newer cloud than the seed, numbered on
    lo, hi = latest.points_world.min(axis=0) - 0.5, latest.points_world.max(axis=0) + 0.5
    assert np.all((points >= lo) & (points <= hi)), "decoded points are not where the clouds are"
    small = asyncio.run(two("?max_points=100"))
    assert all(len(decode_cloud(m)[0]) == 100 for m in small)  # the clouds hold > 200: thinned to the budget


def test_a_page_beyond_loopback_gets_deflated_clouds_and_one_on_loopback_plain(served) -> None:
    def flags(message: bytes) -> int:
        return HEADER.unpack_from(message)[2]

    async def one() -> bytes:
        async with websockets.connect(live_url(served, "")) as ws:
            return await asyncio.wait_for(ws.recv(), 10)

    plain = asyncio.run(one())
    assert flags(plain) & DEFLATED == 0
    # Starlette's test client is a peer called "testclient": not this machine's loopback.
    app = create_app(served.runtime, AuthPolicy(None, loopback=True), manage_runtime=False)
    with TestClient(app) as client, client.websocket_connect("ws://127.0.0.1/api/v1/live/points") as ws:
        deflated = ws.receive_bytes()
    assert flags(deflated) & DEFLATED
    points, colors, _, _ = decode_cloud(deflated)
    n = len(points)
    assert n > 200 and len(deflated) < 0.8 * (HEADER.size + 8 * n)  # 8 B a point before deflate


def test_live_points_refuse_a_bad_budget(served) -> None:
    async def refused() -> tuple[dict, int]:
        async with websockets.connect(live_url(served, "?max_points=lots")) as ws:
            message = json.loads(await asyncio.wait_for(ws.recv(), 10))
            with pytest.raises(websockets.ConnectionClosed) as closed:
                await asyncio.wait_for(ws.recv(), 10)
            return message, closed.value.rcvd.code

    message, code = asyncio.run(refused())
    assert "max_points must be a whole number" in message["error"] and code == 1008


def test_xr_page_without_its_bundle_says_what_is_missing(tmp_path: pathlib.Path) -> None:
    """An install where npm never ran: /xr/ is a 503 page naming the missing bundle and how to build
    it, not the page itself (which would sit on "loading…"); once the bundle is there, the page."""
    from fastapi import FastAPI

    from server.routes.xr import make_xr_router

    (tmp_path / "xr").mkdir()
    (tmp_path / "xr" / "index.html").write_text((REPO / "web" / "xr" / "index.html").read_text())
    app = FastAPI()
    app.include_router(make_xr_router(None, tmp_path))  # the page's routes never touch the runtime
    with TestClient(app) as client:
        missing = client.get("/xr/")
        assert missing.status_code == 503 and missing.headers["content-type"].startswith("text/html")
        assert "The headset page is not built" in missing.text
        assert str(tmp_path / "xr" / "dist" / "xr.js") in missing.text and "npm ci &amp;&amp; npm run build" in missing.text
        (tmp_path / "xr" / "dist").mkdir()
        (tmp_path / "xr" / "dist" / "xr.js").write_text("export {};\n")
        page = client.get("/xr/")
        assert page.status_code == 200 and '<script type="module" src="/xr/xr.js">' in page.text


def test_xr_config_carries_the_lod_budgets() -> None:
    config = parse_config({**CONFIG, "xr": {"splat_budget_vr": 750_000, "lod_above_gaussians": 2_000_000}},
                          REPO / "configs")
    s = ThreadedServer(Runtime(config, with_viewer=False), AuthPolicy(None, loopback=True))
    try:
        lod = s.http.get("/api/v1/xr/config").json()["lod"]
    finally:
        s.close()
    assert lod["splat_budget_vr"] == 750_000 and lod["lod_above_gaussians"] == 2_000_000
    assert lod["splat_budget_flat"] == 2_500_000 and 0 < lod["cone_foveate"] <= 1
