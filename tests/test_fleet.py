"""Several robots in one server: two operators drive two simulated robots at once, each robot
taking only its own operator's commands, each operator seeing both robots; one lease and one
e-stop per robot; unknown robots are 404; the per-robot routes keep the token and Origin rules.
Real uvicorn, real websockets, real simulators (their cameras at a small size)."""

from __future__ import annotations

import asyncio
import os
import json
import math
import pathlib
import time

import cv2
import httpx
import numpy as np
import pytest
import websockets

from rf.config import ConfigError, load_config, parse_config
from rf.fusion.cloud_packet import decode_cloud
from server.auth import AuthPolicy
from server.fleet import Fleet
from server.threaded import ThreadedServer
from support import wait_for

REPO = pathlib.Path(__file__).resolve().parent.parent
CAMERA = {"width": 160, "height": 90, "rate_hz": 10.0}
# Robot a at route A's start facing east (+x), robot b at route D's start facing west: a's camera
# (x ≈ -1.42, 2.5 m range) sees no farther east than x ≈ 1.08, b's no farther west than -1.08.
FLEET = {
    "robots": [
        {"name": "a", "colour": "#e6781e", "link": {"type": "sim", "maze": "maze.yaml", "route": "A", "camera": CAMERA},
         "start_pose": {"x_m": -1.5, "y_m": 0.7, "yaw_rad": 0.0}},
        {"name": "b", "colour": [40, 150, 230], "link": {"type": "sim", "maze": "maze.yaml", "route": "D", "camera": CAMERA},
         "start_pose": {"x_m": 1.5, "y_m": -0.7, "yaw_rad": math.pi}},
    ],
    "scene": {"enabled": False},
    "fusion": {"max_points": 5000},
    "server": {"state_rate_hz": 20},
}
TOKEN = "fleet-token"


@pytest.fixture(scope="module")
def served():
    s = ThreadedServer(Fleet.from_config(parse_config(FLEET, REPO / "configs"), with_viewer=False),
                       AuthPolicy(None, loopback=True))
    yield s
    s.close()


@pytest.fixture(autouse=True)
def clean(served):
    """Each test starts with both robots stopped, unleased, their e-stops clear."""
    yield
    for name in ("a", "b"):
        served.http.post(f"/api/v1/robots/{name}/stop")
    wait_for(lambda: all(state(served, n)["lease_holder"] is None for n in ("a", "b")), 5.0, "leases to expire")
    for name in ("a", "b"):  # unheld now: a reset needs no lease id
        assert served.http.post(f"/api/v1/robots/{name}/estop/reset").status_code == 200


def robot_socket(served, name: str) -> str:
    """The per-robot teleop socket's path form, /api/v1/robots/NAME/teleop."""
    return served.ws_url.replace("/api/v1/teleop", f"/api/v1/robots/{name}/teleop")


def state(served, name: str) -> dict:
    r = served.http.get(f"/api/v1/robots/{name}/state")
    assert r.status_code == 200, r.text
    return r.json()


def lease(served, name: str, holder: str) -> str:
    r = served.http.post(f"/api/v1/robots/{name}/lease/acquire", json={"holder": holder})
    assert r.status_code == 200, r.text
    return r.json()["lease_id"]


def drive(served, name: str, lease_id: str, linear: float, angular: float = 0.0) -> httpx.Response:
    return served.http.post(f"/api/v1/robots/{name}/drive", json={
        "lease_id": lease_id, "linear_mps": linear, "angular_rps": angular, "lifetime_s": 0.3})


def moved_m(before: dict, after: dict) -> float:
    return math.hypot(after["x_m"] - before["x_m"], after["y_m"] - before["y_m"])


def turned_rad(before: dict, after: dict) -> float:
    return abs(math.remainder(after["yaw_rad"] - before["yaw_rad"], math.tau))


async def operate(url: str, robot: str, linear: float, angular: float, seconds: float) -> dict:
    """One operator: a teleop socket on `robot`, the lease, joystick input at 30 Hz for `seconds`;
    returns the last telemetry it got."""
    async with websockets.connect(f"{url}?robot={robot}") as ws:
        await ws.send(json.dumps({"type": "acquire", "holder": f"operator-{robot}"}))
        last_state: dict = {}
        while True:
            message = json.loads(await asyncio.wait_for(ws.recv(), 5.0))
            if message["type"] == "state":
                last_state = message
            elif message["type"] == "lease":
                assert message["ok"], message
                break
        end = time.monotonic() + seconds
        seq = 0
        while time.monotonic() < end:
            seq += 1
            await ws.send(json.dumps({"type": "joy", "seq": seq, "client_time_ms": time.perf_counter() * 1e3,
                                      "linear": linear, "angular": angular, "deadman": True}))
            try:
                while True:
                    message = json.loads(await asyncio.wait_for(ws.recv(), 0.001))
                    if message["type"] == "state":
                        last_state = message
                    elif message["type"] == "ack":
                        assert message["ok"], message
            except TimeoutError:
                pass
            await asyncio.sleep(1 / 30)
        return last_state


def test_two_operators_drive_two_robots_at_once_each_by_its_own_commands(served) -> None:
    before = {n: state(served, n)["pose_world"] for n in ("a", "b")}

    async def both():  # operator A drives a straight ahead while B turns b on the spot
        return await asyncio.gather(operate(served.ws_url, "a", 1.0, 0.0, 2.0), operate(served.ws_url, "b", 0.0, 1.0, 2.0))

    seen_a, seen_b = asyncio.run(both())
    after = {n: state(served, n)["pose_world"] for n in ("a", "b")}
    assert moved_m(before["a"], after["a"]) > 0.04 and turned_rad(before["a"], after["a"]) < 0.02, (before, after)
    assert moved_m(before["b"], after["b"]) < 0.005 and turned_rad(before["b"], after["b"]) > 0.3, (before, after)
    # Each operator's telemetry is its own robot's, and lists both robots where they are.
    assert seen_a["robot"] == "a" and seen_b["robot"] == "b"
    assert seen_a["you_hold_lease"] and seen_b["you_hold_lease"]
    for seen in (seen_a, seen_b):
        poses = {r["name"]: r["pose_world"] for r in seen["robots"]}
        assert set(poses) == {"a", "b"}
        assert poses["a"]["x_m"] < -1.3 and poses["b"]["x_m"] > 1.3
        assert {r["name"]: r["lease_holder"] for r in seen["robots"]} == {"a": "operator-a", "b": "operator-b"}


def test_a_lease_on_one_robot_does_not_grant_another(served) -> None:
    lease_a = lease(served, "a", "alice")
    r = drive(served, "b", lease_a, 0.05)
    assert r.status_code == 409, r.text
    assert state(served, "b")["lease_holder"] is None and state(served, "b")["commanded_linear_mps"] == 0.0
    lease_b = lease(served, "b", "bob")  # b is free for another operator while alice holds a
    assert drive(served, "b", lease_b, 0.05).status_code == 200
    assert drive(served, "a", lease_b, 0.05).status_code == 409
    assert state(served, "a")["lease_holder"] == "alice" and state(served, "b")["lease_holder"] == "bob"


def test_estop_on_one_robot_leaves_the_other_drivable(served) -> None:
    lease_a, lease_b = lease(served, "a", "alice"), lease(served, "b", "bob")
    assert served.http.post("/api/v1/robots/a/estop", json={"reason": "test"}).status_code == 200
    assert state(served, "a")["estop"] and not state(served, "b")["estop"]
    assert drive(served, "a", lease_a, 0.05).status_code == 409
    before = state(served, "b")["pose_world"]
    end = time.monotonic() + 1.5
    while time.monotonic() < end:
        assert drive(served, "b", lease_b, 0.05).status_code == 200
        time.sleep(0.1)
    assert moved_m(before, state(served, "b")["pose_world"]) > 0.02
    assert state(served, "a")["linear_mps"] == pytest.approx(0.0, abs=1e-6)


def test_the_single_robot_routes_drive_the_default_robot(served) -> None:
    lease_a = lease(served, "a", "alice")
    assert served.http.get("/api/v1/state").json()["lease_holder"] == "alice"
    assert served.http.post("/api/v1/drive", json={"lease_id": lease_a, "linear_mps": 0.05, "angular_rps": 0.0,
                                                   "lifetime_s": 0.3}).status_code == 200
    robots = served.http.get("/api/v1/robots").json()["robots"]
    assert [(r["name"], r["default"], tuple(r["colour"])) for r in robots] == [
        ("a", True, (0xe6, 0x78, 0x1e)), ("b", False, (40, 150, 230))]
    assert robots[0]["lease_holder"] == "alice" and robots[1]["lease_holder"] is None


def test_an_unknown_robot_is_404_naming_the_served_ones(served) -> None:
    for method, path in (("GET", "state"), ("POST", "drive"), ("POST", "lease/acquire"), ("POST", "stop"),
                         ("POST", "estop"), ("GET", "goals")):
        r = served.http.request(method, f"/api/v1/robots/nope/{path}", json={})
        assert r.status_code == 404, (path, r.text)
        assert "robots: a, b" in r.json()["detail"]

    async def connect(url: str):
        async with websockets.connect(url) as ws:
            message = json.loads(await ws.recv())
            with pytest.raises(websockets.ConnectionClosed) as closed:
                await ws.recv()
            return message, closed.value.rcvd.code

    for url in (f"{served.ws_url}?robot=nope", robot_socket(served, "nope")):
        message, code = asyncio.run(connect(url))
        assert code == 4404 and "no robot named 'nope'" in message["error"], url


def test_each_operators_live_points_show_both_robots(served) -> None:
    def camera_xy(name: str) -> np.ndarray:
        p = state(served, name)["pose_world"]
        return np.array([p["x_m"] + 0.08 * math.cos(p["yaw_rad"]), p["y_m"] + 0.08 * math.sin(p["yaw_rad"])])

    reach_m = 2.5 + 0.05  # the cameras' range
    cameras = {name: camera_xy(name) for name in ("a", "b")}  # 3 m apart: each sees what the other cannot

    def only(points: np.ndarray, name: str) -> np.ndarray:
        other = "b" if name == "a" else "a"
        near = lambda n: np.hypot(*(points[:, :2] - cameras[n]).T) <= reach_m  # noqa: E731
        return near(name) & ~near(other)

    async def one_cloud():
        async with websockets.connect(served.url.replace("http", "ws") + "/api/v1/live/points") as ws:
            for _ in range(40):
                points, colors, _, _ = decode_cloud(await asyncio.wait_for(ws.recv(), 10.0))
                if only(points, "a").sum() > 50 and only(points, "b").sum() > 50:
                    return points, colors
            raise AssertionError("40 clouds, none with both robots' points")

    points, colors = asyncio.run(one_cloud())
    # Each robot's own points are tinted toward its colour: a's (orange) redder than b's (blue).
    mine_a, mine_b = colors[only(points, "a")].astype(float), colors[only(points, "b")].astype(float)
    assert (mine_a[:, 0] - mine_a[:, 2]).mean() > (mine_b[:, 0] - mine_b[:, 2]).mean() + 30


@pytest.fixture(scope="module")
def guarded():
    config = parse_config({**FLEET, "robots": [{**r, "link": {**r["link"], "camera": {"enabled": False}}}
                                               for r in FLEET["robots"]]}, REPO / "configs")
    s = ThreadedServer(Fleet.from_config(config, with_viewer=False), AuthPolicy(TOKEN, loopback=True))
    yield s
    s.close()


def test_per_robot_routes_need_the_token_except_stopping(guarded) -> None:
    bearer = {"Authorization": f"Bearer {TOKEN}"}
    for method, path in (("GET", "/api/v1/robots"), ("GET", "/api/v1/robots/b/state"),
                         ("POST", "/api/v1/robots/b/lease/acquire"), ("POST", "/api/v1/robots/b/drive"),
                         ("POST", "/api/v1/robots/b/estop/reset"), ("PUT", "/api/v1/robots/b/teleop/caps")):
        assert guarded.http.request(method, path, json={}).status_code == 401, path
    r = guarded.http.post("/api/v1/robots/b/lease/acquire", json={"holder": "bob"}, headers=bearer)
    assert r.status_code == 200, r.text
    lease_b = r.json()["lease_id"]
    assert guarded.http.post("/api/v1/robots/b/drive", headers=bearer, json={
        "lease_id": lease_b, "linear_mps": 0.05, "angular_rps": 0.0, "lifetime_s": 0.3}).status_code == 200
    assert guarded.http.post("/api/v1/robots/b/estop", json={}).status_code == 200  # stopping is open
    assert guarded.http.get("/api/v1/robots/b/state", headers=bearer).json()["estop"]
    assert guarded.http.post("/api/v1/robots/b/stop", json={}).status_code == 200
    assert guarded.http.post("/api/v1/robots/b/estop/reset", headers=bearer,
                             json={"lease_id": lease_b}).status_code == 200

    async def untokened_socket(url: str):  # the socket opens, takes stop/e-stop only, and sends no telemetry
        async with websockets.connect(url) as ws:
            await ws.send(json.dumps({"type": "acquire", "holder": "mallory"}))
            return json.loads(await asyncio.wait_for(ws.recv(), 5.0))

    # The robot by query and by path (/api/v1/robots/b/teleop): the same rules.
    for url in (f"{guarded.ws_url}?robot=b", robot_socket(guarded, "b")):
        assert "token is required" in asyncio.run(untokened_socket(url))["error"], url
    assert guarded.http.get("/api/v1/robots/b/state", headers=bearer).json()["lease_holder"] == "bob"  # not mallory


def test_per_robot_routes_refuse_another_origin(guarded) -> None:
    bearer = {"Authorization": f"Bearer {TOKEN}", "Origin": "https://evil.example"}
    r = guarded.http.post("/api/v1/robots/b/lease/acquire", json={"holder": "x"}, headers=bearer)
    assert r.status_code == 403, r.text
    assert guarded.http.post("/api/v1/robots/b/estop", json={}, headers=bearer).status_code == 200  # still open

    async def evil_socket(url: str):
        async with websockets.connect(url, origin="https://evil.example"):
            pass

    for url in (f"{guarded.ws_url}?robot=b&token={TOKEN}", f"{robot_socket(guarded, 'b')}?token={TOKEN}"):
        with pytest.raises(websockets.InvalidStatus) as refused:
            asyncio.run(evil_socket(url))
        assert refused.value.response.status_code == 403, url


def test_the_shipped_fleet_config_loads_three_robots() -> None:
    members = load_config(REPO / "configs" / "sim_fleet.yaml").fleet()  # the shipped one (tests/test_cli.py lists it)
    assert [m.name for m in members] == ["burger1", "burger2", "burger3"]
    assert len({m.colour for m in members}) == 3
    starts = {(m.config.link.start_pose.x_m, m.config.link.start_pose.y_m) for m in members}
    assert len(starts) == 3  # the simulators start where each robot's start_pose says
    assert members[2].config.teleop.max_linear_mps == 0.04 and members[0].config.teleop.max_linear_mps == 0.05


@pytest.mark.parametrize("robots, message", [
    ([{"name": "a"}, {"name": "a"}], "robot names must be unique: a"),
    ([{"name": "A/b"}], "robot name 'A/b' must be"),
    ([{"name": "a", "colour": "orange"}], "colour must be '#rrggbb'"),
    ([{"name": "a", "teleop_caps": {"max_linear_mps": 0.2}}], "teleop_caps.max_linear_mps 0.2 is above"),
])
def test_a_bad_robots_list_is_one_clear_error(robots, message) -> None:
    data = {"robots": [{"link": {"type": "sim"}, **r} for r in robots]}
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace("/", "/")):
        parse_config(data, REPO / "configs")
    with pytest.raises(ConfigError, match="either robots: or link:"):
        parse_config({**data, "link": {"type": "sim"}}, REPO / "configs")


def test_a_single_robot_config_is_one_robot_named_burger() -> None:
    members = parse_config({"link": {"type": "sim"}}, REPO / "configs").fleet()
    assert [(m.name, m.colour) for m in members] == [("burger", (230, 120, 30))]


def test_the_fleet_cloud_drops_a_robot_whose_camera_went_quiet(monkeypatch) -> None:
    from rf.fusion import LiveCloud
    import server.fleet as fleet_module

    class Named:
        def __init__(self, name):
            self.name, self.colour = name, (255, 0, 0)

    def cloud(x: float) -> LiveCloud:
        import viser.transforms as vtf
        return LiveCloud(np.full((3, 3), x, np.float32), np.zeros((3, 3), np.uint8), np.zeros(3, np.uint8), 0.0, 0.0,
                         {}, vtf.SE3.identity())

    combined = fleet_module.FleetCloud([Named("a"), Named("b")])
    clock = [100.0]
    monkeypatch.setattr(fleet_module.time, "monotonic", lambda: clock[0])
    combined.add("a", cloud(1.0))
    combined.add("b", cloud(2.0))
    assert len(combined.last) == 6
    clock[0] += fleet_module.STALE_CLOUD_S + 0.1
    combined.add("b", cloud(2.0))
    assert len(combined.last) == 3 and (combined.last.points_world == 2.0).all()
    assert (combined.last.colors[:, 0] > 80).all()  # tinted toward red


def test_the_render_takes_a_robot(served) -> None:
    def follow(robot: str | None) -> httpx.Response:
        params = {"view": "follow", "width": 64, "height": 48, "layers": "live,twin"} | ({"robot": robot} if robot else {})
        return served.http.get("/api/v1/render", params=params)

    default, a, b = follow(None), follow("a"), follow("b")
    assert default.status_code == a.status_code == b.status_code == 200, b.text
    assert a.content != b.content  # b's follow camera, at the other end of the maze
    r = follow("nope")
    assert r.status_code == 404 and "nope" in r.json()["detail"]


def test_a_render_for_one_robot_draws_the_others_twins_in_their_colours(served) -> None:
    """Looking at b in a render made for a: b's twin is there (it was only the chosen robot's),
    tinted toward b's blue, not a's orange."""
    wait_for(lambda: state(served, "b")["pose_world"] is not None, 10.0, "b's first pose")
    b = state(served, "b")["pose_world"]
    look = {"view": "look_at", "eye_x": b["x_m"], "eye_y": b["y_m"] - 0.8, "eye_z": 0.6,
            "target_x": b["x_m"], "target_y": b["y_m"], "target_z": 0.1, "width": 96, "height": 72, "layers": "twin"}
    r = served.http.get("/api/v1/render", params=look | {"robot": "a"})
    assert r.status_code == 200, r.text
    rgb = cv2.cvtColor(cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB).astype(float)
    drawn = rgb.sum(axis=2) > 0  # the background is black
    if os.environ.get("RF_SHOTS"):
        cv2.imwrite(os.path.join(os.environ["RF_SHOTS"], "fleet_render_b_for_a.png"), cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_COLOR))
    assert drawn.mean() > 0.01, f"b's twin fills {drawn.mean():.3f} of a render aimed at it"
    red, _, blue = rgb[drawn].mean(axis=0)
    assert blue > red + 20, (red, blue)
