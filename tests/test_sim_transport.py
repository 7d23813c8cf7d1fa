"""The simulator's camera through the robot's encoders (rf.sim.transport, `link.transport`): what the
server gets equals the rendered frame (raw exactly, png/rvl to the millimetre), the uplink is metered
with the bytes each transport takes, and the served default (`make run`) takes a decode path."""

from __future__ import annotations

import pathlib
import time

import numpy as np
import pydantic
import pytest

from rf.config import load_config
from rf.frames import camera_mount
from rf.links.base import RgbdFrame
from rf.sim import transport
from rf.sim.config import SimLinkConfig
from rf.sim.link import SimLink

REPO = pathlib.Path(__file__).resolve().parent.parent
MOUNT = camera_mount(0.08, 0.0, 0.16)
CAMERA = {"width": 320, "height": 180}
LATENCY_S = 0.04  # the simulated camera's delivery delay where a test measures the frames' age


def frames_through(name: str, steps: int = 12) -> tuple[SimLink, list[RgbdFrame]]:
    link = SimLink(SimLinkConfig(manual_step=True, camera=CAMERA, transport=name), MOUNT)
    got: list[RgbdFrame] = []
    link.rgbd.subscribe(got.append)
    link.start()
    for _ in range(steps):
        link.step(1 / 30)
    return link, got


def test_every_transport_delivers_the_rendered_frame() -> None:
    rendered = {}
    for name in ("raw", "png", "rvl"):
        link, frames = frames_through(name)
        assert len(frames) >= 10
        rendered[name] = frames[-1]
        link.close()
    raw = rendered["raw"]
    assert raw.depth.dtype == np.float32 and raw.depth_scale_m == 1.0
    for name in ("png", "rvl"):
        f = rendered[name]
        assert f.depth.dtype == np.uint16 and f.depth_scale_m == 0.001
        assert f.camera == raw.camera  # the same simulated instant (deterministic manual stepping)
        np.testing.assert_array_equal(f.color, raw.color)
        np.testing.assert_array_equal(f.depth > 0, raw.depth > 0)
        assert np.abs(f.depth * 0.001 - raw.depth).max() <= 0.0005 + 1e-6  # millimetres, rounded
        assert (raw.depth > 0).mean() > 0.5  # the maze in view, not an empty frame


def test_uplink_telemetry_names_the_transport_and_counts_its_bytes() -> None:
    figures = {}
    for name in ("raw", "png", "rvl"):
        camera = dict(CAMERA, rate_hz=20.0, latency_s=LATENCY_S)
        link = SimLink(SimLinkConfig(camera=camera, transport=name), MOUNT)  # its own threads, wall clock
        link.start()
        time.sleep(2.5)
        figures[name] = status = link.uplink()
        link.close()
        assert status.transport == transport.label(name)
        assert status.frame_rate_hz is not None and 10 <= status.frame_rate_hz <= 22
        # Capture → received in the link's clock (float32 stamps): the camera's delivery delay, plus up to a physics step.
        assert status.frame_age_ms is not None and LATENCY_S * 1e3 - 0.5 <= status.frame_age_ms < LATENCY_S * 1e3 + 30
    assert figures["rvl"].transport == "compressedDepth rvl (16UC1) + rgb8 colour"
    per_frame = {name: f.mbps * 1e6 / 8 / f.frame_rate_hz for name, f in figures.items()}
    colour_bytes = 320 * 180 * 3
    assert per_frame["raw"] == pytest.approx(320 * 180 * 4 + colour_bytes, rel=0.25)
    for name in ("png", "rvl"):  # compressed depth: a fraction of the 16-bit image, on top of the raw colour
        assert colour_bytes < per_frame[name] < colour_bytes * 1.1 + 0.5 * 320 * 180 * 2, name
    assert figures["raw"].decode_ms == 0.0 and figures["rvl"].decode_ms > 0.0


def test_millimetres_round_and_drop_what_is_not_a_reading() -> None:
    depth = np.array([[0.0, np.nan, np.inf, 1.2344, 1.2346, 70.0]], dtype=np.float32)
    np.testing.assert_array_equal(transport.millimetres(depth, 1.0), [[0, 0, 0, 1234, 1235, 65535]])


def test_an_unknown_transport_is_refused() -> None:
    with pytest.raises(pydantic.ValidationError, match="transport"):
        SimLinkConfig(transport="carrier-pigeon")
    with pytest.raises(ValueError, match="carrier-pigeon"):
        transport.make_carrier("carrier-pigeon")


def test_the_served_default_takes_a_decode_path() -> None:
    config = load_config(REPO / "configs" / "sim_maze.yaml")
    assert config.link.transport == "rvl"
    assert SimLinkConfig().transport == "rvl"


def test_state_carries_the_uplink() -> None:
    """GET /api/v1/state (and so the console's uplink row) shows the transport, rate, age and Mbit/s."""
    from rf.config import parse_config
    from server.auth import AuthPolicy
    from server.runtime import Runtime
    from server.threaded import ThreadedServer

    config = parse_config({
        "link": {"type": "sim", "maze": "maze.yaml", "camera": dict(CAMERA, rate_hz=15.0), "transport": "png"},
        "robot": {"start_pose": {"x_m": -1.5, "y_m": 0.7, "yaw_rad": 0.0}},
        "scene": {"enabled": False}, "localise": {"enabled": False},
    }, REPO / "configs")
    served = ThreadedServer(Runtime(config, with_viewer=False), AuthPolicy(None, loopback=True))
    try:
        time.sleep(2.5)
        uplink = served.http.get("/api/v1/state").json()["uplink"]
    finally:
        served.close()
    assert uplink["transport"] == "compressedDepth png (16UC1) + rgb8 colour"
    # 15 Hz configured; a starved 2-core machine renders fewer. The figures are there and sane.
    assert 2 <= uplink["frame_rate_hz"] <= 17 and uplink["mbps"] > 0.2 and uplink["frame_age_ms"] >= 0
    assert uplink["decode_ms"] > 0 and uplink["throttle_ms"] is None
