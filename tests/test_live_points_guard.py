"""The live-points websocket's guards, in process: another origin's page is refused before the
handshake completes, and only a page on the server's own loopback gets the byte ceiling lifted.

(tests/test_server_security.py tries the foreign origin against a real uvicorn server too.)
"""

from __future__ import annotations

import pathlib
import re

import numpy as np
import pytest
import viser.transforms as vtf
from starlette.testclient import TestClient
from starlette.testclient import WebSocketDenialResponse

from rf.config import parse_config
from rf.fusion.cloud_packet import BYTES_PER_POINT, decode_cloud, select_points
from rf.fusion.live_cloud import LiveCloud
from server.app import create_app
from server.auth import AuthPolicy
from server.routes.live_points import MAX_POINT_BUDGET, parse_budget
from server.runtime import Runtime
from support import DEFAULT_WAIT_S, RecordingLink, wait_for

REPO = pathlib.Path(__file__).resolve().parent.parent
POINTS = 20_000
# 0.5 Mbit/s at 10 clouds a second: ~6 kB a cloud, some hundreds of points, far below POINTS.
CEILING_MBPS, RATE_HZ = 0.5, 10.0


@pytest.fixture(scope="module")
def app():
    config = parse_config({
        "link": {"type": "sim", "maze": "maze.yaml", "camera": {"enabled": False}},
        "scene": {"enabled": False},
        "viewer": {"max_mbps": CEILING_MBPS, "cloud_rate_hz": RATE_HZ, "min_cloud_rate_hz": RATE_HZ,
                   "near_field_points": 100},
    }, REPO / "configs")
    link = RecordingLink()  # the clouds are set below: no simulator to build (seconds per mutant)
    link.start()
    runtime = Runtime(config, link=link, with_viewer=False)
    rng = np.random.default_rng(0)
    runtime.frames.last = LiveCloud(
        rng.uniform(-1, 1, (POINTS, 3)).astype(np.float32), rng.integers(0, 255, (POINTS, 3), np.uint8),
        np.zeros(POINTS, np.uint8), 100.0, 0.0, {}, vtf.SE3.identity())
    yield create_app(runtime, AuthPolicy(None, loopback=True), manage_runtime=False)
    runtime.arbiter.close()


def first_cloud(app, peer: tuple[str, int], origin: str | None = None) -> np.ndarray:
    headers = {"origin": origin} if origin else {}
    with TestClient(app, client=peer) as client, \
            client.websocket_connect("ws://127.0.0.1/api/v1/live/points", headers=headers) as ws:
        return decode_cloud(ws.receive_bytes())[0]


def test_a_foreign_origin_gets_no_live_points(app) -> None:
    for origin in ("http://evil.example", "null", "http://127.0.0.1.evil.example"):
        with pytest.raises(WebSocketDenialResponse) as refused:  # the handshake fails: no cloud sent
            first_cloud(app, ("127.0.0.1", 50000), origin=origin)
        assert refused.value.status_code == 403 and "Origin" in refused.value.json()["detail"], origin
    assert len(first_cloud(app, ("127.0.0.1", 50000), origin="http://127.0.0.1")) == POINTS  # its own page


def test_the_byte_ceiling_is_lifted_only_on_the_servers_loopback(app) -> None:
    per_cloud_points = CEILING_MBPS * 1e6 / 8 / RATE_HZ / BYTES_PER_POINT
    for peer in (("127.0.0.1", 50000), ("::1", 50000)):
        assert len(first_cloud(app, peer)) == POINTS, peer  # memory is no link: everything, at once
    for peer in (("192.168.1.20", 50000), ("10.0.0.7", 50000), ("testclient", 50000)):
        n = len(first_cloud(app, peer))
        assert 0 < n <= per_cloud_points, (peer, n, per_cloud_points)


@pytest.mark.parametrize("value, budget", [(1, 1), ("1", 1), (" 42 ", 42), (MAX_POINT_BUDGET, MAX_POINT_BUDGET),
                                           (str(MAX_POINT_BUDGET), MAX_POINT_BUDGET)])
def test_a_point_budget_is_1_to_the_maximum(value, budget: int) -> None:
    assert parse_budget(value) == budget


@pytest.mark.parametrize("value, words", [
    (0, f"max_points must be 1..{MAX_POINT_BUDGET}, got 0"), (MAX_POINT_BUDGET + 1, f"got {MAX_POINT_BUDGET + 1}"),
    (True, "got True"), (2.0, "got 2.0"), (None, "got None"), ("1.5", "max_points must be a whole number, got '1.5'"),
    ("-3", "max_points must be a whole number, got '-3'"), ("", "a whole number"),
])
def test_a_bad_point_budget_is_refused_naming_it(value, words: str) -> None:
    with pytest.raises(ValueError, match=re.escape(words)):
        parse_budget(value)


def test_a_page_on_loopback_gets_the_point_budget_it_asks_for(app) -> None:
    """(Which points fill it, the newest frame first, is select_points': tests/test_cloud_packet.py.
    Here every point is of the newest frame.)"""
    with TestClient(app, client=("127.0.0.1", 50000)) as client, \
            client.websocket_connect("ws://127.0.0.1/api/v1/live/points?max_points=500") as ws:
        assert len(decode_cloud(ws.receive_bytes())[0]) == 500


def small_cloud(new: bool) -> LiveCloud:
    rng = np.random.default_rng(3)
    n = 200
    return LiveCloud(rng.uniform(-2, 2, (n, 3)).astype(np.float32), np.full((n, 3), 90, np.uint8), np.zeros(n, np.uint8),
                     12.5, 0.01, {}, vtf.SE3.identity(), new_mask=np.full(n, new))


def test_a_message_is_deflated_only_when_asked_and_decodes_the_same() -> None:
    from rf.fusion.cloud_packet import DEFLATED, HEADER
    from server.routes.live_points import cloud_message

    cloud = small_cloud(new=False)
    plain, n_plain = cloud_message(cloud, 1000, 4, deflate=False)
    packed, n_packed = cloud_message(cloud, 1000, 4, deflate=True)
    flags = [HEADER.unpack_from(m)[2] & DEFLATED for m in (plain, packed)]
    assert flags == [0, DEFLATED] and n_plain == n_packed == 200
    for (a, b) in zip(decode_cloud(plain), decode_cloud(packed)):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("deflate", [False, True])
def test_only_a_deflated_streams_bytes_a_point_are_learnt_from_its_messages(deflate: bool) -> None:
    """A raw stream (a loopback page's) costs the packet's BYTES_PER_POINT a point and a header:
    its plans keep BYTES_PER_POINT, whatever the header adds to a small cloud (200 points: +0.1 B).
    A deflated one's plans follow what its messages have cost. (The plans use it once the link
    limits the stream.)"""
    import asyncio

    from rf.fusion.view_budget import SAMPLE_WEIGHT, ViewBudget
    from server.routes.live_points import _Client

    class Socket:  # what `_Client` uses of a WebSocket: its scope (no pacing here) and send_bytes
        scope: dict = {}

        def __init__(self) -> None:
            self.sent: list[bytes] = []
            self.sent_one = asyncio.Event()

        async def send_bytes(self, message: bytes) -> None:
            self.sent.append(message)
            self.sent_one.set()

    async def one_cloud() -> tuple[ViewBudget, bytes]:
        socket = Socket()
        budget = ViewBudget(100.0, RATE_HZ, RATE_HZ, 100, BYTES_PER_POINT)
        client = _Client(socket, 1000, lambda: False, budget, 1.5, 0.05, deflate=deflate)  # type: ignore[arg-type]
        client.on_cloud(small_cloud(new=False))
        sender = asyncio.create_task(client.send_loop())
        sent = asyncio.create_task(socket.sent_one.wait())
        await asyncio.wait({sender, sent}, timeout=DEFAULT_WAIT_S, return_when=asyncio.FIRST_COMPLETED)
        assert sent.done(), sender.exception() if sender.done() else "no cloud sent"
        sender.cancel()
        return budget, socket.sent[0]

    budget, message = asyncio.run(one_cloud())
    if deflate:
        assert budget.bytes_per_point == pytest.approx(BYTES_PER_POINT + SAMPLE_WEIGHT * (len(message) / 200 - BYTES_PER_POINT))
    else:
        assert len(message) > 200 * BYTES_PER_POINT and budget.bytes_per_point == BYTES_PER_POINT


def test_new_points_are_highlighted_only_when_asked() -> None:
    from rf.fusion.live_cloud import HIGHLIGHT_RGB
    from server.routes.live_points import cloud_message

    cloud = small_cloud(new=True)
    _, shown, _, _ = decode_cloud(cloud_message(cloud, 1000, 1, highlight_changes=True)[0])
    _, plain, _, _ = decode_cloud(cloud_message(cloud, 1000, 1, highlight_changes=False)[0])
    assert np.abs(shown.astype(int) - np.array(HIGHLIGHT_RGB)).max() <= 8  # (RGB565 on the wire)
    assert np.abs(plain.astype(int) - 90).max() <= 8


def test_the_links_cut_keeps_the_near_field_and_thins_the_far_field_from_its_start_voxel() -> None:
    from rf.fusion.view_thinning import thin_near_first
    from server.routes.live_points import LinkThinning, cloud_message

    rng = np.random.default_rng(5)
    n = 2000  # a 2 m cube, the camera 0.5 m off its centre
    cloud = LiveCloud(rng.uniform(-1, 1, (n, 3)).astype(np.float32), np.full((n, 3), 90, np.uint8),
                      np.zeros(n, np.uint8), 12.5, 0.01, {}, vtf.SE3.from_translation(np.array([0.5, 0.0, 0.0])))
    camera_world = np.array([0.5, 0.0, 0.0], np.float32)
    cuts = {}
    for far_voxel_start_m in (0.1, 0.3):  # the far field's first voxel size decides how much of it fits
        link = LinkThinning(max_points=400, near_m=0.3, far_voxel_start_m=far_voxel_start_m)
        message, kept = cloud_message(cloud, 1000, 1, link=link)
        # The newest 1000 by the point budget, then the link's cut of those around the camera.
        budgeted = cloud.points_world[select_points(cloud.age_frames, 1000)]
        expected = budgeted[thin_near_first(budgeted, camera_world, 400, 0.3, far_voxel_start_m).keep]
        points = decode_cloud(message)[0]
        assert kept == len(points) == len(expected) < 400  # one point a voxel beyond 0.3 m fits
        np.testing.assert_allclose(points, expected, atol=0.01)  # (quantised on the wire)
        cuts[far_voxel_start_m] = kept
    assert cuts[0.1] != cuts[0.3]


def test_the_messages_defaults_are_highlighted_and_not_deflated() -> None:
    """bench/bench_xr.py's figures are of messages made with the defaults."""
    from server.routes.live_points import cloud_message

    cloud = small_cloud(new=True)
    assert cloud_message(cloud, 1000, 2) == cloud_message(cloud, 1000, 2, highlight_changes=True, deflate=False)


def test_a_bad_budget_at_connect_is_an_error_message_and_the_close_code_1008(app) -> None:
    from starlette.websockets import WebSocketDisconnect

    value = "x" * 200  # a long refusal: the close reason is its first 120 characters
    with pytest.raises(ValueError) as bad:
        parse_budget(value)
    with TestClient(app, client=("127.0.0.1", 50000)) as client, \
            client.websocket_connect(f"ws://127.0.0.1/api/v1/live/points?max_points={value}") as ws:
        assert ws.receive_json() == {"type": "error", "error": str(bad.value)}
        with pytest.raises(WebSocketDisconnect) as closed:
            ws.receive_bytes()
    assert (closed.value.code, closed.value.reason) == (1008, str(bad.value)[:120])


def test_a_budget_message_sets_the_next_clouds_budget_and_a_bad_one_is_answered(app) -> None:
    from rf.fusion.live_cloud import HIGHLIGHT_RGB

    runtime = app.state.runtime
    with TestClient(app, client=("127.0.0.1", 50000)) as client, \
            client.websocket_connect("ws://127.0.0.1/api/v1/live/points") as ws:
        points, _, _, seq = decode_cloud(ws.receive_bytes())
        assert (len(points), seq) == (POINTS, 1)
        ws.send_text('{"max_points": 50}')
        ws.send_text('{"max_points": 0}')
        ws.send_text("[50]")  # not an object: no budget in it
        # Answered in order: once both errors are in, the budget of 50 was taken before them.
        assert ws.receive_json() == {"type": "error", "error": f"max_points must be 1..{MAX_POINT_BUDGET}, got 0"}
        assert ws.receive_json() == {"type": "error", "error": f"max_points must be 1..{MAX_POINT_BUDGET}, got None"}
        runtime.view_clouds.publish(small_cloud(new=True))  # the next fused cloud, its points new
        points, colors, _, seq = decode_cloud(ws.receive_bytes())
        assert (len(points), seq) == (50, 2)
        # New points highlighted (no 3D view: its changes layer is on), RGB565 on the wire.
        assert np.abs(colors.astype(int) - np.array(HIGHLIGHT_RGB)).max() <= 8


def test_a_remote_pages_clouds_are_cut_to_its_link_deflated_and_planned_at_their_deflated_size(app) -> None:
    """A page beyond loopback: each cloud within the link's plan (`ViewBudget`, from the packet's
    8 bytes a point), deflated; the plan after a cloud follows what its deflated points cost."""
    from rf.fusion.cloud_packet import DEFLATED, HEADER
    from rf.fusion.view_budget import ViewBudget
    from server.routes.live_points import DEFAULT_POINT_BUDGET, LinkThinning, cloud_message

    runtime = app.state.runtime
    viewer = runtime.config.viewer
    budget = ViewBudget.of(viewer, BYTES_PER_POINT)  # told what the route's own budget is told
    # Then a cloud mostly beyond the near field (1.5 m) around the camera: its far field is thinned
    # from runtime.far_voxel_start_m up; the same cloud again, only the plan changes.
    rng = np.random.default_rng(7)
    far = LiveCloud(rng.uniform(-8, 8, (POINTS, 3)).astype(np.float32), rng.integers(0, 255, (POINTS, 3), np.uint8),
                    np.zeros(POINTS, np.uint8), 101.0, 0.0, {}, vtf.SE3.identity())
    clouds = [runtime.frames.last, far, far]
    with TestClient(app, client=("192.168.1.20", 50000)) as client, \
            client.websocket_connect("ws://127.0.0.1/api/v1/live/points") as ws:
        plans = []
        for i, cloud in enumerate(clouds):
            if i:
                runtime.view_clouds.publish(cloud)
            message = ws.receive_bytes()
            plans.append(budget.plan(min(len(cloud), DEFAULT_POINT_BUDGET)))
            link = LinkThinning(plans[-1].max_points, viewer.near_field_m, runtime.far_voxel_start_m)
            expected, n = cloud_message(cloud, DEFAULT_POINT_BUDGET, i + 1, True, link, deflate=True)
            assert HEADER.unpack_from(message)[2] & DEFLATED, i
            assert message == expected, (i, len(decode_cloud(message)[0]), n)
            budget.sent(n, None, len(message))
    # The next plan follows the last message's bytes a point (random points barely deflate: a little over 8).
    assert plans[2].max_points != plans[1].max_points


def test_a_page_leaving_is_no_failure_and_a_failing_send_is_logged(app, monkeypatch, caplog) -> None:
    from server.routes import live_points

    runtime = app.state.runtime
    listeners = len(runtime.view_clouds._listeners)
    with TestClient(app, client=("127.0.0.1", 50000)) as client:
        with client.websocket_connect("ws://127.0.0.1/api/v1/live/points") as ws:
            ws.receive_bytes()
        # The route ends with the page (its subscription gone), not with an error.
        wait_for(lambda: len(runtime.view_clouds._listeners) == listeners, 5.0, "the route to unsubscribe")
        assert not [r for r in caplog.records if r.name == live_points.log.name]
        failure = ValueError("encoder bug")  # (a RuntimeError is starlette's for a socket gone: not logged)

        def failing(*args, **kwargs):
            raise failure

        monkeypatch.setattr(live_points, "cloud_message", failing)
        with client.websocket_connect("ws://127.0.0.1/api/v1/live/points") as ws:
            wait_for(lambda: len(runtime.view_clouds._listeners) == listeners, 5.0, "the failed route to end")
    logged = [r for r in caplog.records if r.name == live_points.log.name]
    assert [(r.levelname, r.getMessage()) for r in logged] == [("ERROR", "live points websocket failed")]
    assert logged[0].exc_info[1] is failure


def test_a_remote_pages_socket_is_paced_to_its_links_ceiling(app) -> None:
    """Under uvicorn (server.pacing) each websocket carries its `SocketPacing`; here a stand-in in
    the scope records the rate the route sets before each cloud: the ceiling over LINK_SHARE."""
    from rf.fusion.view_budget import LINK_SHARE
    from server.pacing import PACING_EXTENSION

    class Rates:
        def __init__(self) -> None:
            self.set_bytes_per_s: list[float | None] = []

        def set(self, bytes_per_s: float | None) -> None:
            self.set_bytes_per_s.append(bytes_per_s)

    rates = Rates()

    async def paced(scope, receive, send):
        scope.setdefault("extensions", {})[PACING_EXTENSION] = rates
        await app(scope, receive, send)

    with TestClient(paced, client=("192.168.1.20", 50000)) as client, \
            client.websocket_connect("ws://127.0.0.1/api/v1/live/points") as ws:
        ws.receive_bytes()
    assert rates.set_bytes_per_s == [pytest.approx(CEILING_MBPS * 1e6 / 8 / LINK_SHARE)]
