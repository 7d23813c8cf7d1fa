"""`GET /api/v1/render` mounted on a bare FastAPI app, and the `rf render` CLI."""

from __future__ import annotations

import pathlib
import subprocess
import sys
import textwrap

import cv2
import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from rf.cli import main as rf_main
from rf.frames import se2_to_se3
from rf.render.renderer import Renderer
from rf.render.view import RenderInputs
from rf.scene.io import save_scene
from server.routes.render import make_render_router
from tests.render_scenes import wall

REPO = pathlib.Path(__file__).resolve().parent.parent
LOOK_X = {"view": "look_at", "eye_x": 0, "eye_y": 0, "eye_z": 0, "target_x": 1, "target_y": 0, "target_z": 0}


@pytest.fixture(scope="module")
def state() -> dict:
    return {"inputs": RenderInputs(Renderer(wall(2.0), "cpu"))}


@pytest.fixture(scope="module")
def client(state: dict) -> TestClient:
    app = FastAPI()
    app.include_router(make_render_router(lambda: state["inputs"]))
    return TestClient(app)


def _decode(body: bytes) -> np.ndarray:
    image = cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_COLOR)
    assert image is not None
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def test_png_of_the_asked_size_and_jpeg(client: TestClient) -> None:
    r = client.get("/api/v1/render", params={**LOOK_X, "width": 96, "height": 64})
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    assert r.content[:8] == b"\x89PNG\r\n\x1a\n"
    image = _decode(r.content)
    assert image.shape == (64, 96, 3)
    assert np.abs(image[32, 48].astype(int) - np.array([0.2, 0.6, 0.9]) * 255).max() < 20  # the wall
    r = client.get("/api/v1/render", params={**LOOK_X, "width": 40, "height": 30, "format": "jpeg", "quality": 70})
    assert r.status_code == 200 and r.headers["content-type"] == "image/jpeg"
    assert _decode(r.content).shape == (30, 40, 3)


def test_pose_view_matches_the_equivalent_look_at(client: TestClient) -> None:
    # Optical axes x right, y down, z forward looking along world +x: R = [[0,0,1],[-1,0,0],[0,-1,0]].
    pose = {"view": "pose", "x": 0, "y": 0, "z": 0, "qw": 0.5, "qx": -0.5, "qy": 0.5, "qz": -0.5, "width": 48, "height": 32}
    a = client.get("/api/v1/render", params=pose)
    b = client.get("/api/v1/render", params={**LOOK_X, "width": 48, "height": 32})
    assert a.status_code == b.status_code == 200
    assert np.abs(_decode(a.content).astype(int) - _decode(b.content).astype(int)).max() <= 1


def test_live_point_in_front_visible_behind_hidden(client: TestClient, state: dict) -> None:
    renderer = state["inputs"].renderer
    red = np.array([[255, 0, 0]], np.uint8)
    try:
        for x_m, visible in ((1.0, True), (3.0, False)):
            state["inputs"] = RenderInputs(renderer, np.array([[x_m, 0, 0]], np.float32), red, point_radius_px=3)
            image = _decode(client.get("/api/v1/render", params={**LOOK_X, "width": 64, "height": 48}).content)
            centre = image[22:26, 30:34].reshape(-1, 3).astype(int)
            assert bool(np.any((centre[:, 0] > 200) & (centre[:, 1] < 60))) == visible
    finally:
        state["inputs"] = RenderInputs(renderer)


def test_follow_view_needs_a_pose_then_shows_the_twin(client: TestClient, state: dict) -> None:
    r = client.get("/api/v1/render", params={"view": "follow", "width": 64, "height": 48})
    assert r.status_code == 409 and "pose" in r.json()["detail"]
    renderer = state["inputs"].renderer
    try:
        state["inputs"] = RenderInputs(renderer, T_world_base=se2_to_se3(0.5, 0.0, 0.0))
        r = client.get("/api/v1/render", params={"view": "follow", "width": 64, "height": 48})
        assert r.status_code == 200 and _decode(r.content).shape == (48, 64, 3)
    finally:
        state["inputs"] = RenderInputs(renderer)


@pytest.mark.parametrize(
    "params, message",
    [
        ({**LOOK_X, "width": 8}, "width"),
        ({**LOOK_X, "height": 5000}, "height"),
        ({**LOOK_X, "target_x": 0}, "coincide"),
        ({**LOOK_X, "eye_y": "nan"}, "finite"),
        ({**LOOK_X, "eye_z": "inf"}, "finite"),
        ({"view": "pose", "x": 0, "y": 0, "z": 0, "qw": 0, "qx": 0, "qy": 0, "qz": 0}, "zero"),
        ({"view": "pose", "x": 0, "y": 0, "qw": 1, "qx": 0, "qy": 0, "qz": 0}, "z is required"),
        ({"view": "look_at", "eye_x": 0}, "required"),
        ({**LOOK_X, "format": "gif"}, "format"),
        ({**LOOK_X, "quality": 0}, "quality"),
        ({**LOOK_X, "fov_deg": 0}, "fov_deg"),
        ({**LOOK_X, "fov_deg": "nan"}, "fov_deg"),
        ({**LOOK_X, "fov_deg": "inf"}, "fov_deg"),
        ({"view": "orbit"}, "view"),
    ],
)
def test_bad_requests_are_422_with_a_message(client: TestClient, params: dict, message: str) -> None:
    r = client.get("/api/v1/render", params=params)
    assert r.status_code == 422
    assert message in str(r.json()["detail"])


def test_cli_renders_a_scene_file(tmp_path, capsys) -> None:
    scene_path = tmp_path / "wall.ply"
    save_scene(wall(2.0), scene_path)
    registration = tmp_path / "T.yaml"
    registration.write_text("T_world_scene: {scale: 1.0, translation: [1.0, 0.0, 0.0]}\n")  # wall moves to x = 3
    out = tmp_path / "view.png"
    argv = ["render", str(scene_path), "--look-at", "0", "0", "0", "1", "0", "0", "--width", "64", "--height", "48", "-o", str(out)]
    assert rf_main(argv + ["--T-world-scene", str(registration)]) == 0
    assert "64x48" in capsys.readouterr().out
    image = _decode(out.read_bytes())
    assert image.shape == (48, 64, 3) and image[24, 32, 2] > 180
    assert rf_main(["render", str(tmp_path / "missing.ply"), "--look-at", "0", "0", "0", "1", "0", "0", "-o", str(out)]) == 2  # a user error, as every rf command
    assert "missing.ply" in capsys.readouterr().err


def test_follow_view_draws_what_the_3d_view_draws(client: TestClient, state: dict) -> None:
    """The follow render shows the goal markers and the twin cut in half, as the 3D view's follow
    mode does; `layers=` picks what is drawn, and an unknown layer is refused."""
    from rf.render.cameras import FollowCameraConfig, RenderCamera
    from rf.render.view import render_view
    from server.goals import NEXT_RGB

    pose = se2_to_se3(0.0, 0.0, 0.0)
    white = (1.0, 1.0, 1.0)
    saved = state["inputs"]
    state["inputs"] = RenderInputs(None, T_world_base=pose, background_rgb=white, goals=((0.6, 0.0, NEXT_RGB),))
    try:
        def drawn(layers: str | None) -> np.ndarray:
            params = {"view": "follow", "width": 160, "height": 120, **({} if layers is None else {"layers": layers})}
            r = client.get("/api/v1/render", params=params)
            assert r.status_code == 200, r.text
            return _decode(r.content)

        def blue(image: np.ndarray) -> int:
            return int(np.sum(np.abs(image.astype(int) - NEXT_RGB).max(axis=2) < 40))

        def ink(image: np.ndarray) -> int:
            return int(np.sum(image.astype(int).sum(axis=2) < 3 * 255 - 30))

        everything = drawn(None)
        assert blue(everything) > 20, "no goal marker in the follow render"
        twin_only = drawn("twin")
        assert blue(twin_only) == 0 and ink(twin_only) > 50
        assert ink(drawn("")) == 0  # nothing asked, nothing drawn
        camera = RenderCamera.follow(pose, RenderCamera.intrinsics_from_fov(160, 120, FollowCameraConfig().vertical_fov_deg),
                                     FollowCameraConfig())  # fmt: skip
        whole = render_view(RenderInputs(None, T_world_base=pose, background_rgb=white, layers=frozenset({"twin"})), camera).rgb
        assert ink(twin_only) < 0.8 * ink(whole), "the follow render's twin is not cut"
        r = client.get("/api/v1/render", params={"view": "follow", "layers": "twin,ghosts"})
        assert r.status_code == 422 and "ghosts" in r.json()["detail"]
    finally:
        state["inputs"] = saved


def test_a_render_past_its_timeout_says_why(state: dict) -> None:
    """A slow machine's 503 names the limit, what the render was doing, and what to change."""
    from server.routes.render import RenderLimits

    app = FastAPI()
    app.include_router(make_render_router(lambda: state["inputs"], RenderLimits(4096 * 4096, 2, 0.001)))
    with TestClient(app) as client:
        r = client.get("/api/v1/render", params={**LOOK_X, "width": 1024, "height": 768})
    assert r.status_code == 503, r.text
    detail = r.json()["detail"]
    assert detail.startswith("the render took longer than 0.001 s (server.render_timeout_s); it was still ")
    assert "ask for a smaller width x height or fewer layers, or raise server.render_timeout_s" in detail
    assert any(stage in detail for stage in ("worker thread", "preparing", "waiting for the render", "Gaussians at 1024x768"))


def test_a_process_exiting_with_a_render_in_flight_exits_cleanly() -> None:
    """A render still running when the process ends (timed out, or the server stopped mid-render)
    finishes before the interpreter goes: on the loop's daemon pool it was killed inside torch and
    the process aborted (exit 134, "terminate called without an active exception")."""
    script = textwrap.dedent("""
        from fastapi import FastAPI
        from fastapi.testclient import TestClient
        from rf.render.renderer import Renderer
        from rf.render.view import RenderInputs
        from server.routes.render import RenderLimits, make_render_router
        from tests.render_scenes import wall

        inputs = RenderInputs(Renderer(wall(2.0), "cpu"))
        app = FastAPI()
        app.include_router(make_render_router(lambda: inputs, RenderLimits(4096 * 4096, 2, 0.001)))
        with TestClient(app) as client:
            r = client.get("/api/v1/render", params={"view": "look_at", "eye_x": 0, "eye_y": 0, "eye_z": 0,
                           "target_x": 1, "target_y": 0, "target_z": 0, "width": 1024, "height": 768})
        assert r.status_code == 503, r.text
        print("503 and out")
    """)
    done = subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert "503 and out" in done.stdout, done.stderr[-2000:]
    assert done.returncode == 0, f"exit {done.returncode}: {done.stderr[-500:]}"
