"""Per-viewer live clouds through the real relay (`/viewer/ws` → viser): each 3D view gets its own
cloud within its own budget, the relay's sends reach that view's budget, and the console reads
and sets it over REST. These views are on loopback, which has no configured ceiling; the ceiling
over a real (shaped) link is tests/test_remote_link.py's."""

from __future__ import annotations

import asyncio
import pathlib
import time

import pytest

from peers import viser_viewer
from peers.viser_viewer import Received
from rf.config import parse_config
from rf.fusion.view_budget import LINK_SHARE, VISER_BYTES_PER_POINT
from server.auth import AuthPolicy
from server.runtime import Runtime
from server.threaded import ThreadedServer, free_port
from support import wait_for

REPO = pathlib.Path(__file__).resolve().parent.parent
MEASURE_S = 3.0
CEILING_MBPS = 1.0  # viewer.max_mbps: the ceiling of a view beyond loopback (these views are not)
SCENE, PREVIEW = 3000, 1000  # Gaussians in the scene, in its preview


@pytest.fixture(scope="module")
def served():
    config = parse_config(
        {
            "link": {"type": "sim", "maze": "maze.yaml", "camera": {"width": 320, "height": 180, "rate_hz": 15}},
            "robot": {"start_pose": {"x_m": -1.5, "y_m": 0.7, "yaw_rad": 0.0}},
            "scene": {"maze": {"n_gaussians": SCENE, "seed": 0}},
            "viewer": {"max_mbps": CEILING_MBPS, "cloud_rate_hz": 15, "min_cloud_rate_hz": 5, "scene_preview_gaussians": PREVIEW},
            "server": {"viser_port": free_port()},
        },
        REPO / "configs",
    )
    # Start-up (the scene, the simulator, viser) is not what is measured: at load 34 it took over 30 s.
    s = ThreadedServer(Runtime(config), AuthPolicy(None, loopback=True), start_timeout_s=120)
    yield s
    s.close()


def watch(served, seconds: float, on_open=None, answer_delay_s: float = 0.0) -> list[Received]:
    url = served.url.replace("http://", "ws://") + "/viewer/ws"
    return viser_viewer.watch(url, seconds, origin=served.url, on_open=on_open, answer_delay_s=answer_delay_s)


def mbps(frames: list[Received], since_s: float) -> float:
    return sum(f.nbytes for f in frames if f.t_s >= since_s) * 8 / 1e6 / MEASURE_S


def test_each_view_gets_its_own_cloud_within_its_own_budget(served) -> None:
    """A view throttled to its own 0.5 Mbit/s is held there; the other, on loopback, is held neither
    to that nor to the configured ceiling. How much the loopback view can get depends on what this
    (loaded) machine fuses, so it is measured against what was offered in the same window: the
    clouds published while it watched, at viser's 9 bytes a point."""
    runtime = served.runtime
    wait_for(lambda: runtime.frames.last is not None and len(runtime.frames.last) > 5_000, 30, "large live clouds")
    settle_s = 3.0  # the scene, the twin and the first clouds
    published: list[tuple[float, int]] = []
    unsubscribe = runtime.clouds.subscribe(lambda cloud: published.append((time.monotonic(), len(cloud))))

    async def two_views():
        def throttle_second():  # the newest client is the second view
            wait_for(lambda: len(runtime.viewer.clients()) >= 2, 10, "both views")
            runtime.viewer.set_budget_override([max(runtime.viewer.clients())], 0.5)

        first = asyncio.create_task(watch(served, settle_s + MEASURE_S))
        await asyncio.sleep(0.2)
        second = asyncio.create_task(watch(served, settle_s + MEASURE_S, on_open=lambda: asyncio.to_thread(throttle_second)))
        return await first, await second

    started = time.monotonic()
    try:
        full, throttled = asyncio.run(two_views())
    finally:
        unsubscribe()
    since = started + settle_s + 0.2
    full_mbps, throttled_mbps = mbps(full, since), mbps(throttled, since)
    offered_mbps = sum(n for t, n in published if since <= t < since + MEASURE_S) * VISER_BYTES_PER_POINT * 8 / 1e6 / MEASURE_S
    figures = dict(full=full_mbps, throttled=throttled_mbps, offered=offered_mbps)
    # One view's own 0.5 Mbit/s holds (plus viser's framing and the twin's pose updates), for that
    # view only: (a bound from above, which a slower machine only helps).
    assert throttled_mbps < 0.5 * 1.5, figures
    # The loopback view gets most of what was fused (latest wins: a frame can be skipped) ...
    assert full_mbps > 0.5 * offered_mbps, figures
    # ... so well past the configured ceiling, wherever the machine fused enough to tell.
    assert full_mbps > min(1.5 * CEILING_MBPS, 0.5 * offered_mbps), figures


def test_the_relay_reports_sends_to_the_views_budget_and_rest_reads_it(served) -> None:
    runtime = served.runtime
    seen = {}

    async def look():
        await asyncio.sleep(2.5)
        await asyncio.to_thread(tag_and_ask)

    def tag_and_ask():
        view = next(iter(runtime.viewer.clients().values()))
        view.console_tag = "test-console-tag"  # as the console's page would tell it
        seen["report"] = served.http.get("/api/v1/view/stream", params={"console_tag": "test-console-tag"})
        seen["set"] = served.http.put("/api/v1/view/stream", json={"console_tag": "test-console-tag", "max_mbps": 1.5})
        seen["after"] = served.http.get("/api/v1/view/stream", params={"console_tag": "test-console-tag"})
        seen["unknown"] = served.http.get("/api/v1/view/stream", params={"console_tag": "nobody-has-this"})
        seen["unknown_put"] = served.http.put("/api/v1/view/stream", json={"console_tag": "nobody-has-this", "max_mbps": 1.0})
        seen["bad"] = served.http.put("/api/v1/view/stream", json={"console_tag": "test-console-tag", "max_mbps": -1})

    asyncio.run(watch(served, 3.0, on_open=look))
    report = seen["report"].json()["views"][0]
    assert report["delivered_mbps"] > 0.1  # the relay's sends reached this view's budget
    assert report["ceiling_mbps"] is None and report["override_mbps"] is None  # loopback: no ceiling
    # Its budget is then the link's alone: unlimited while the link has room, or LINK_SHARE of what
    # its sends measured (at a load of 5 on 2 cores this test's client read slowly enough for that).
    link_mbps = report["link_mbps"]
    assert report["budget_mbps"] == (None if link_mbps is None else pytest.approx(LINK_SHARE * link_mbps))
    assert report["points_per_frame"] > 0 and report["rate_hz"] > 1.0
    assert seen["set"].status_code == 200
    after = seen["after"].json()["views"][0]
    assert after["override_mbps"] == pytest.approx(1.5) and after["budget_mbps"] <= 1.5
    assert seen["unknown"].status_code == 200 and seen["unknown"].json()["views"] == []
    assert seen["unknown_put"].status_code == 404 and "console tag" in seen["unknown_put"].json()["detail"]
    assert seen["bad"].status_code == 422


def test_a_new_view_gets_a_preview_of_the_splats_then_the_whole_scene(served) -> None:
    frames = asyncio.run(watch(served, 4.0, answer_delay_s=0.5))  # as a view behind a slow link
    scenes = [f for f in frames if "GaussianSplatsMessage:/scene/splats" in f.kinds]
    assert len(scenes) == 2, [f.kinds for f in frames]
    first, whole = scenes
    assert 0.8 * PREVIEW <= first.splat_counts[0] <= PREVIEW and whole.splat_counts == (SCENE,)
    # The whole scene only after this view confirmed the preview (its answer to the storage read).
    requests = [i for i, f in enumerate(frames) if "LocalStorageGetItemRequestMessage:" in f.kinds]
    assert requests and frames.index(first) <= requests[0] < frames.index(whole)
    # No live cloud while the splats load (here over a second, at 15 clouds/s): it would queue
    # behind them on a slow link.
    between = frames[frames.index(first):frames.index(whole) + 1]
    assert whole.t_s - first.t_s >= 0.5 and not any("PointCloudMessage:/live" in f.kinds for f in between)
    assert any("PointCloudMessage:/live" in f.kinds for f in frames[frames.index(whole) + 1:])


def test_the_splats_layer_hides_every_views_splats(served) -> None:
    viewer = served.runtime.viewer

    async def toggle():
        wait_for(lambda: viewer._splats.handles(), 5, "a view's splats")  # noqa: SLF001
        viewer.set_layer("splats", False)
        await asyncio.sleep(0.5)
        viewer.set_layer("splats", True)

    frames = asyncio.run(watch(served, 2.5, on_open=lambda: toggle()))
    splats = [visible for f in frames for name, visible in f.visibility if name == "/scene/splats"]
    # Shown when added, then hidden and shown again by the layer: the whole scene, when it follows
    # the preview while the layer is off, is added hidden. Repeats merged: shown, hidden, shown.
    # The add's "shown" may never reach the view: viser's send buffer replaces a node's unsent
    # visibility message with the next one for the same node (its redundancy key), and on a busy
    # machine the hide came before the buffer was flushed (CI: hidden, hidden, shown).
    runs = [v for i, v in enumerate(splats) if i == 0 or v != splats[i - 1]]
    assert runs in ([True, False, True], [False, True]), splats


def test_a_console_keeps_its_view_on_the_preview_and_gets_the_whole_scene_back(served) -> None:
    """PUT view/splats: the console keeps its view on the preview (a slow link), and back."""
    runtime = served.runtime
    seen = {}

    def put(detail: str, tag: str = "slow-view-console"):
        return served.http.put("/api/v1/view/splats", json={"console_tag": tag, "detail": detail})

    def report() -> dict:
        return served.http.get("/api/v1/view/stream", params={"console_tag": "slow-view-console"}).json()["views"][0]

    def steps():
        wait_for(lambda: runtime.viewer.clients(), 20, "the view")
        views = runtime.viewer.clients()
        views[max(views)].console_tag = "slow-view-console"  # the newest: this test's (an earlier one may linger)
        wait_for(lambda: report()["scene_gaussians"] == SCENE, 20, "the whole scene")
        seen["preview"] = put("preview")
        wait_for(lambda: report()["scene_gaussians"] < SCENE, 20, "back to the preview")
        seen["on_preview"] = report()
        seen["whole"] = put("whole")
        wait_for(lambda: report()["scene_gaussians"] == SCENE, 20, "the whole scene again")
        seen["bad"] = put("half")
        seen["unknown"] = put("preview", tag="nobody-has-this")

    async def look():
        await asyncio.to_thread(steps)

    frames = asyncio.run(watch(served, 12.0, on_open=look))  # the steps take 1-2 s; load may stretch them
    counts = [c for f in frames for c in f.splat_counts]
    assert counts == [counts[0], SCENE, counts[0], SCENE] and counts[0] < SCENE  # preview, whole, preview, whole
    assert seen["preview"].status_code == 200 and seen["whole"].status_code == 200
    assert seen["on_preview"]["splat_detail"] == "preview" and seen["on_preview"]["scene_gaussians"] == counts[0]
    assert seen["bad"].status_code == 422 and seen["unknown"].status_code == 404
