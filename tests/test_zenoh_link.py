"""The Zenoh link against a real Zenoh robot (tests/peers/zenoh_robot.py) in a subprocess, over loopback.

The peer speaks ROS 2 CDR on zenoh-bridge-ros2dds (or rmw_zenoh) key expressions and prints every
cmd_vel it receives; the link is the product's. Peer to peer, and through a Zenoh router opened
in this test process (zenoh-python opens `router` sessions), with TLS and user/password checked
against that router.
"""

from __future__ import annotations

import datetime
import json
import math
import os
import pathlib
import select
import signal
import subprocess
import sys
import threading
import time
from typing import Any, Callable, Iterator

import numpy as np
import pytest
import viser.transforms as vtf
import zenoh
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from rf.config import ConfigError, parse_config
from rf.fusion import FusionConfig, FusionPipeline, PoseBuffer
from rf.links import ros2_cdr
from rf.links.base import LinkDown, LinkState, VelocityCommand
from rf.links.zenoh_link import ZenohLink, ZenohLinkConfig
from server.threaded import free_port
from support import wait_for

TESTS = pathlib.Path(__file__).resolve().parent
TOKEN = "rf/test/robot/alive"
CAMERA = dict(depth_topic="/camera/depth/compressedDepth", color_topic="/camera/color/compressed",
              camera_info_topic="/camera/depth/camera_info")
PEER_MOUNT_M = (0.064, 0.0315, 0.160)  # base_footprint → the optical frame in the peer's /tf_static


class ZenohRobot:
    """The Zenoh test robot as a subprocess (so a test can kill -9 it); `commands` as it received them."""

    def __init__(self, fixtures: pathlib.Path, *args: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "peers.zenoh_robot", "--fixtures", str(fixtures), *args],
            cwd=TESTS, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
            env={**os.environ, "PYTHONPATH": str(TESTS.parent)},  # this checkout's rf, not an installed one
        )
        ready, _, _ = select.select([self.proc.stdout], [], [], 60.0)  # numba and OpenCV load slowly on a busy machine
        line = self.proc.stdout.readline() if ready else ""
        if line.strip() != "READY":
            self.kill()
            raise RuntimeError(f"zenoh robot did not start (got {line!r})")
        self.commands: list[tuple[float, float, float]] = []  # (time.time(), linear m/s, angular rad/s)
        self.transforms: list[list[str]] = []  # [parent, child, x, y, z, qx, qy, qz, qw] from /tf
        self.unparsed: list[str] = []  # side-channel lines of neither form (the fixture fails the test on any)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        # Keeps reading past a bad line: a reader that died on one stopped counting everything after
        # it, and the robot then blocked on its full stdout pipe.
        for line in self.proc.stdout:
            fields = line.split()
            if fields[:1] == ["CMD"] and len(fields) == 4:
                self.commands.append((float(fields[1]), float(fields[2]), float(fields[3])))
            elif fields[:1] == ["TF"] and len(fields) == 10:
                self.transforms.append(fields[1:])
            else:
                self.unparsed.append(line)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=5)


def session_config(mode: str, listen: list[str] = (), connect: list[str] = (), **extra: Any) -> zenoh.Config:
    config = {"mode": mode, "scouting": {"multicast": {"enabled": False}}, "listen": {"endpoints": list(listen)},
              "connect": {"endpoints": list(connect)}, **extra}
    return zenoh.Config.from_json5(json.dumps(config))


@pytest.fixture
def robots(fixtures_dir) -> Iterator[Callable[..., ZenohRobot]]:
    made: list[ZenohRobot] = []

    def make(*args: str) -> ZenohRobot:
        made.append(ZenohRobot(fixtures_dir, *args))
        return made[-1]

    yield make
    for robot in made:
        robot.kill()
    assert not [line for robot in made for line in robot.unparsed], "the robot's side channel had lines the test could not read"


@pytest.fixture
def links() -> Iterator[Callable[..., ZenohLink]]:
    made: list[ZenohLink] = []

    def make(**overrides: Any) -> ZenohLink:
        config = dict(reconnect_min_s=0.05, reconnect_max_s=0.4, liveliness_key=TOKEN)
        config.update(overrides)
        made.append(ZenohLink(ZenohLinkConfig(**config)))
        made[-1].start()
        return made[-1]

    yield make
    for link in made:
        link.close()


@pytest.fixture
def router() -> Iterator[str]:
    """A Zenoh router in this process; its endpoint."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = zenoh.open(session_config("router", listen=[endpoint]))
    yield endpoint
    session.close()


def drive(link: ZenohLink, command: VelocityCommand, seconds: float, hz: float = 20.0) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        link.send_velocity(command)
        time.sleep(1.0 / hz)


def peer_to_peer(robots) -> tuple[ZenohRobot, dict]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    robot = robots("--mode", "peer", "--listen", endpoint, "--token", TOKEN)
    return robot, dict(mode="peer", connect=[endpoint])


# ---- driving -------------------------------------------------------------------------------------

def test_zero_first_then_the_drive_reaches_the_robot_and_odometry_follows(robots, links) -> None:
    robot, where = peer_to_peer(robots)
    link = links(**where)
    odometry = []
    link.odometry.subscribe(odometry.append)
    wait_for(lambda: link.connected, 10.0, "the link up")
    assert link.status.detail.startswith(where["connect"][0])
    wait_for(lambda: robot.commands, 2.0, "the connect zero")
    assert robot.commands[0][1:] == (0.0, 0.0)  # the first thing the robot hears: zero
    sent_s = time.time()
    drive(link, VelocityCommand(0.2, 0.4), 1.0)
    moving = [c for c in robot.commands if c[1] == 0.2]
    assert moving and moving[0][2] == 0.4
    assert moving[0][0] - sent_s < 0.2  # one-way through Zenoh and the robot's decode, on a loaded machine
    wait_for(lambda: odometry[-1].T_odom_base.translation()[0] > 0.1, 3.0, "the odometry to move forward")
    assert odometry[-1].angular_rps == pytest.approx(0.4)


def test_frames_carry_the_robots_mount_and_fuse_into_points(robots, links) -> None:
    robot, where = peer_to_peer(robots)
    link = links(**where, **CAMERA)
    poses, frames, batteries = PoseBuffer(2.0, 2.0), [], []
    link.odometry.subscribe(poses.add)
    link.rgbd.subscribe(frames.append)
    link.battery.subscribe(batteries.append)
    # The first RVL decode compiles (numba); the frames queued meanwhile may miss their colour.
    coloured = lambda: [f for f in frames if f.color is not None]  # noqa: E731
    wait_for(lambda: len(coloured()) >= 3, 30.0, "three RGB-D frames with their colour")
    frame = coloured()[-1]
    assert frame.depth.shape == (90, 160) and frame.depth.dtype == np.uint16 and frame.depth_scale_m == 0.001
    assert frame.color is not None and frame.color.shape == (90, 160, 3) and frame.color_order == "bgr"
    assert np.allclose(frame.T_base_camera.translation(), PEER_MOUNT_M)  # from /tf_static, not the config
    assert frame.camera.width == 160 and frame.camera.fx == pytest.approx(525.0 / 4)
    pipeline = FusionPipeline(FusionConfig(), frame.T_base_camera, vtf.SE3.identity(), poses)
    cloud = pipeline.fuse(frame)
    assert len(cloud.points_world) > 2000
    assert 0.05 < float(np.median(cloud.points_world[:, 0])) < 5.0  # in front of the robot
    # Mbit/s needs 0.2 s of bytes in the meter's window. On a loaded machine the robot's process can
    # stall while the link decodes frames that came before (seen at a load of 8: 1.5 Hz and no
    # Mbit/s yet), so the figures are awaited, not sampled once.
    uplink = wait_for(lambda: (u := link.uplink()).frame_rate_hz and u.mbps and u, 5.0, "the uplink's rates")
    assert uplink.transport == "zenoh compressedDepth rvl (16UC1) + jpeg colour"
    # The robot sends a battery state a second (its first before the link listened): three frames
    # can come sooner (CI: none yet).
    wait_for(lambda: batteries, 5.0, "a battery state")
    assert batteries[-1].voltage_v == pytest.approx(11.9) and batteries[-1].percentage == pytest.approx(0.87)


def test_publishes_the_localisers_map_to_odom_on_tf(robots, links) -> None:
    robot, where = peer_to_peer(robots)
    link = links(**where, map_to_odom_topic="/tf", map_to_odom_rate_hz=20.0)
    T_map_odom = vtf.SE3.from_rotation_and_translation(vtf.SO3.from_z_radians(0.5), np.array([1.0, -2.0, 0.0]))
    link.provide_map_to_odom(lambda: T_map_odom)
    wait_for(lambda: link.connected, 10.0, "the link up")
    try:
        wait_for(lambda: len(robot.transforms) >= 10, 10.0, "ten map -> odom transforms at the robot")
    except AssertionError as exc:  # should it recur (a CI run timed out here once), say what each side saw
        raise AssertionError(f"{exc}; robot saw {len(robot.transforms)} /tf and {len(robot.commands)} cmd_vel, "
                             f"its reader {'alive' if robot._reader.is_alive() else 'dead'} ({len(robot.unparsed)} unparsed lines), exit {robot.proc.poll()}; "
                             f"link {link.status}, supervisor {'alive' if link._thread.is_alive() else 'dead'}") from exc
    parent, child, *values = robot.transforms[-1]
    assert (parent, child) == ("map", "odom")
    qw = math.cos(0.25)
    assert np.allclose([float(v) for v in values], [1.0, -2.0, 0.0, 0.0, 0.0, math.sin(0.25), qw])


def test_a_failing_map_to_odom_does_not_stop_the_command_watchdog(robots, links) -> None:
    """map → odom is published on the thread that runs the watchdog: the localiser raising there
    must not leave a moving command on the robot."""
    robot, where = peer_to_peer(robots)
    link = links(**where, map_to_odom_topic="/tf", command_timeout_ms=300)

    def broken() -> vtf.SE3:
        raise RuntimeError("localiser bug")

    link.provide_map_to_odom(broken)
    wait_for(lambda: link.connected, 10.0, "the link up")
    time.sleep(0.2)  # a few supervisor passes, each calling broken()
    link.send_velocity(VelocityCommand(0.1, 0.0))
    wait_for(lambda: robot.commands and robot.commands[-1][1] == 0.1, 2.0, "the drive at the robot")
    wait_for(lambda: robot.commands[-1][1:] == (0.0, 0.0), 2.0, "the watchdog's zero at the robot")
    assert robot.transforms == []


def test_without_a_map_to_odom_topic_nothing_goes_to_tf(robots, links) -> None:
    robot, where = peer_to_peer(robots)
    link = links(**where)
    link.provide_map_to_odom(lambda: vtf.SE3.identity())
    wait_for(lambda: link.connected, 10.0, "the link up")
    time.sleep(0.5)
    assert robot.transforms == []


def test_rmw_zenoh_keys_with_the_type_hash_and_the_attachment(robots, links) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    robot = robots("--mode", "peer", "--listen", endpoint, "--token", TOKEN, "--key-scheme", "rmw_zenoh",
                   "--distro", "jazzy", "--stamped", "--namespace", "/bot1", "--camera-hz", "5")
    watcher = zenoh.open(session_config("peer", connect=[endpoint]))
    seen: list[tuple[str, bytes | None]] = []
    twist_hash = ros2_cdr.type_hash("jazzy", "geometry_msgs/msg/TwistStamped")
    key = f"0/bot1/cmd_vel/geometry_msgs::msg::dds_::TwistStamped_/{twist_hash}"
    watcher.declare_subscriber(key, lambda s: seen.append((str(s.key_expr), s.attachment and s.attachment.to_bytes())))
    try:
        link = links(mode="peer", connect=[endpoint], key_scheme="rmw_zenoh", ros_distro="jazzy", twist_stamped=True,
                     namespace="/bot1", **CAMERA)
        frames = []
        link.rgbd.subscribe(frames.append)
        wait_for(lambda: link.connected, 10.0, "the link up")
        drive(link, VelocityCommand(0.1, 0.0), 0.3)
        wait_for(lambda: any(c[1] == 0.1 for c in robot.commands), 2.0, "the drive at the robot")
        assert robot.commands[0][1:] == (0.0, 0.0)
        assert seen and seen[0][0] == key and twist_hash == "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64"
        attachment = seen[-1][1]
        assert attachment is not None and len(attachment) == 8 + 8 + 16  # int64 sequence, int64 stamp, GID
        assert int.from_bytes(attachment[:8], "little") == len(seen)
        # /tf_static went out once, before the link listened: from the advanced publisher's cache.
        wait_for(lambda: frames and frames[-1].T_base_camera is not None, 30.0, "a frame placed with the robot's mount")
        assert np.allclose(frames[-1].T_base_camera.translation(), PEER_MOUNT_M)
    finally:
        watcher.close()


def test_a_robot_in_another_namespace_is_not_driven(robots, links) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    robot = robots("--mode", "peer", "--listen", endpoint, "--token", TOKEN, "--namespace", "/bot2", "--camera-hz", "0")
    link = links(mode="peer", connect=[endpoint], namespace="/bot1")
    # The robot is there (its token seen) before its odometry could be: then a second of /bot2's 30 Hz.
    wait_for(lambda: "no odometry on /odom" in link.status.detail, 10.0, "the robot's token at the link")
    time.sleep(1.0)
    assert link.status.state is LinkState.CONNECTING and "no odometry on /odom" in link.status.detail
    with pytest.raises(LinkDown, match="down"):
        link.send_velocity(VelocityCommand(0.1, 0.0))
    assert robot.commands == []


# ---- safety --------------------------------------------------------------------------------------

def test_through_a_router_survives_kill_9_with_a_zero_first_reconnect(router, robots, links) -> None:
    args = ("--mode", "client", "--connect", router, "--token", TOKEN, "--camera-hz", "0")
    robot = robots(*args)
    link = links(mode="client", connect=[router])
    states: list[LinkState] = []
    link.status_changed.subscribe(lambda s: states.append(s.state))
    wait_for(lambda: link.connected, 10.0, "the link up through the router")
    drive(link, VelocityCommand(0.15, 0.3), 0.3)
    robot.kill()
    killed_s = time.monotonic()
    wait_for(lambda: link.status.state is LinkState.DISCONNECTED, 3.0, "the robot's loss noticed")
    noticed_s = time.monotonic() - killed_s
    assert "liveliness token" in link.status.detail
    for _ in range(5):
        with pytest.raises(LinkDown, match="down"):
            link.send_velocity(VelocityCommand(0.123, 0.0))
        time.sleep(0.02)
    restarted = robots(*args)
    wait_for(lambda: link.connected, 10.0, "the link up again")
    assert link.status.reconnects == 1
    time.sleep(0.3)
    assert restarted.commands and restarted.commands[0][1:] == (0.0, 0.0)  # zero first
    assert all(c[1:] == (0.0, 0.0) for c in restarted.commands)  # nothing from before the outage
    link.send_velocity(VelocityCommand(0.05, 0.0))
    wait_for(lambda: restarted.commands[-1][1] == 0.05, 2.0, "a new command after the reconnect")
    assert LinkState.DISCONNECTED in states and states[-1] is LinkState.CONNECTED
    assert noticed_s < 1.0


def test_stale_odometry_takes_the_link_down_and_back_with_zero_first(robots, links) -> None:
    robot, where = peer_to_peer(robots)
    link = links(**where, odom_timeout_s=0.5)
    wait_for(lambda: link.connected, 10.0, "the link up")
    drive(link, VelocityCommand(0.1, 0.0), 0.2)
    robot.proc.send_signal(signal.SIGSTOP)  # frozen: its session and token stay, its odometry stops
    try:
        wait_for(lambda: link.status.state is LinkState.DISCONNECTED, 3.0, "stale odometry noticed")
        assert "odometry on /odom stale" in link.status.detail
        with pytest.raises(LinkDown):
            link.send_velocity(VelocityCommand(0.1, 0.0))
        before = len(robot.commands)
    finally:
        robot.proc.send_signal(signal.SIGCONT)
    wait_for(lambda: link.connected, 5.0, "the link up again")
    time.sleep(0.3)
    after = robot.commands[before:]
    # The zero sent on going down (queued while the robot was frozen) and the reconnect's zero.
    assert after and all(c[1:] == (0.0, 0.0) for c in after)
    assert link.status.reconnects == 1


def test_without_the_robots_liveliness_token_the_link_stays_down(robots, links) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    robot = robots("--mode", "peer", "--listen", endpoint, "--camera-hz", "0")  # no --token
    link = links(mode="peer", connect=[endpoint])
    time.sleep(1.5)
    assert not link.connected and "no liveliness token on rf/test/robot/alive" in link.status.detail
    with pytest.raises(LinkDown):
        link.send_velocity(VelocityCommand(0.1, 0.0))
    assert robot.commands == []


def test_command_watchdog_and_quiet_while_idle(robots, links) -> None:
    robot, where = peer_to_peer(robots)
    link = links(**where, command_timeout_ms=300, idle_zero_count=3)
    events = []
    link.events.subscribe(events.append)
    wait_for(lambda: link.connected, 10.0, "the link up")
    link.send_velocity(VelocityCommand(0.1, 0.0))
    wait_for(lambda: events, 2.0, "the link's own zero after the command timeout")
    assert events[0].kind == "command_timeout"
    wait_for(lambda: robot.commands[-1][1:] == (0.0, 0.0), 2.0, "that zero at the robot")
    moving, zero = robot.commands[-2:]  # as the robot received them
    assert moving[1] == 0.1 and 0.25 < zero[0] - moving[0] < 0.6
    before = len(robot.commands)
    link.send_velocity(VelocityCommand(0.1, 0.0))
    drive(link, VelocityCommand.zero(), 0.5)  # the arbiter's idle stream: 10 zeros
    time.sleep(0.2)
    assert [c[1:] for c in robot.commands[before:]] == [(0.1, 0.0)] + [(0.0, 0.0)] * 3  # then quiet


def test_close_commands_zero(robots, links) -> None:
    robot, where = peer_to_peer(robots)
    link = links(**where)
    wait_for(lambda: link.connected, 10.0, "the link up")
    link.send_velocity(VelocityCommand(0.1, 0.0))
    wait_for(lambda: robot.commands and robot.commands[-1][1] == 0.1, 2.0, "the command at the robot")
    link.close()
    wait_for(lambda: robot.commands[-1][1:] == (0.0, 0.0), 2.0, "the zero on close")
    assert link.status.state is LinkState.CLOSED


# ---- security ------------------------------------------------------------------------------------

def _certificates(folder: pathlib.Path) -> dict[str, pathlib.Path]:
    """A CA, a localhost certificate it signed (the router's) and an unrelated CA, as PEM files."""
    now = datetime.datetime.now(datetime.timezone.utc)

    def cert(subject: str, key, issuer: str, issuer_key, ca: bool) -> x509.Certificate:
        builder = (x509.CertificateBuilder().subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, subject)]))
                   .issuer_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, issuer)]))
                   .public_key(key.public_key()).serial_number(x509.random_serial_number())
                   .not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(now + datetime.timedelta(days=1))
                   .add_extension(x509.BasicConstraints(ca=ca, path_length=None), critical=True))
        if not ca:
            builder = builder.add_extension(x509.SubjectAlternativeName([x509.DNSName("localhost")]), critical=False)
        return builder.sign(issuer_key, hashes.SHA256())

    files = {}
    ca_key, other_key, router_key = (ec.generate_private_key(ec.SECP256R1()) for _ in range(3))
    for name, certificate in (("ca", cert("rf test CA", ca_key, "rf test CA", ca_key, True)),
                              ("other_ca", cert("someone else", other_key, "someone else", other_key, True)),
                              ("router", cert("localhost", router_key, "rf test CA", ca_key, False))):
        files[name] = folder / f"{name}.pem"
        files[name].write_bytes(certificate.public_bytes(serialization.Encoding.PEM))
    files["router_key"] = folder / "router_key.pem"
    files["router_key"].write_bytes(router_key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                                             serialization.NoEncryption()))
    return files


def test_tls_with_the_right_ca_connects_and_with_another_is_refused_clearly(tmp_path, links) -> None:
    files = _certificates(tmp_path)
    port = free_port()
    tls = {"listen_certificate": str(files["router"]), "listen_private_key": str(files["router_key"])}
    router = zenoh.open(session_config("router", listen=[f"tls/localhost:{port}"], transport={"link": {"tls": tls}}))
    try:
        good = links(mode="client", connect=[f"tls/localhost:{port}"], tls={"root_ca_certificate": files["ca"]})
        wait_for(lambda: "zenoh session open" in good.status.detail, 10.0, "a TLS session to the router")
        bad = links(mode="client", connect=[f"tls/localhost:{port}"], tls={"root_ca_certificate": files["other_ca"]})
        wait_for(lambda: bad.status.state is LinkState.DISCONNECTED, 10.0, "the refusal")
        assert f"zenoh session to tls/localhost:{port} could not open" in bad.status.detail
        missing = links(mode="client", connect=[f"tls/localhost:{port}"], tls={"root_ca_certificate": tmp_path / "nope.pem"})
        wait_for(lambda: missing.status.state is LinkState.DISCONNECTED, 5.0, "the missing file named")
        assert f"tls.root_ca_certificate: no such file {tmp_path / 'nope.pem'}" in missing.status.detail
    finally:
        router.close()


def test_user_password_auth(tmp_path, links, monkeypatch) -> None:
    users = tmp_path / "users.txt"
    users.write_text("operator:right-password\n")
    port = free_port()
    router = zenoh.open(session_config("router", listen=[f"tcp/127.0.0.1:{port}"],
                                       transport={"auth": {"usrpwd": {"dictionary_file": str(users)}}}))
    try:
        monkeypatch.setenv("RF_TEST_ZENOH_PASSWORD", "right-password")
        good = links(mode="client", connect=[f"tcp/127.0.0.1:{port}"], auth={"user": "operator", "password_env": "RF_TEST_ZENOH_PASSWORD"})
        wait_for(lambda: "zenoh session open" in good.status.detail, 10.0, "an authenticated session")
        bad = links(mode="client", connect=[f"tcp/127.0.0.1:{port}"], auth={"user": "operator", "password": "wrong"})
        wait_for(lambda: bad.status.state is LinkState.DISCONNECTED, 10.0, "the refusal")
        assert "could not open" in bad.status.detail
        unset = links(mode="client", connect=[f"tcp/127.0.0.1:{port}"], auth={"user": "operator", "password_env": "RF_TEST_UNSET_VARIABLE"})
        wait_for(lambda: "RF_TEST_UNSET_VARIABLE is not set" in unset.status.detail, 5.0, "the unset variable named")
    finally:
        router.close()


def test_config_errors_are_one_line_each(tmp_path) -> None:
    def error(link: dict) -> str:
        with pytest.raises(ConfigError) as info:
            parse_config({"link": {"type": "zenoh", **link}, "scene": {"enabled": False}}, tmp_path)
        return str(info.value)

    assert "tls/ and quic/ endpoints need a tls: section" in error({"connect": ["tls/router:7447"]})
    assert "exactly one of password or password_env" in error({"auth": {"user": "u", "password": "p", "password_env": "E"}})
    assert "depth_topic needs camera_info_topic" in error({"depth_topic": "/d"})
    assert "client mode needs at least one connect endpoint" in error({"connect": []})
    config = parse_config({"link": {"type": "zenoh", "connect": ["tls/r:7447"], "tls": {"root_ca_certificate": "certs/ca.pem"}},
                           "scene": {"enabled": False}}, tmp_path)
    assert config.link.tls.root_ca_certificate == tmp_path / "certs/ca.pem"  # relative to the config file


# ---- shipped configs and serving -------------------------------------------------------------------

def test_the_shipped_zenoh_config_and_router_configs_load(monkeypatch) -> None:
    from rf.config import load_config
    from server.scene_source import make_link

    # This checkout's configs/ (an editable install's rf.configs may point at another checkout;
    # tests/test_cli.py checks that `rf config list` names the file).
    configs = TESTS.parent / "configs"
    config = load_config(configs / "turtlebot3_zenoh.yaml")
    link = config.link
    assert isinstance(link, ZenohLinkConfig) and link.namespace == "/tb3_0" and link.auth.password_env == "RF_ZENOH_PASSWORD"
    assert isinstance(make_link(config, config.robot.camera_mount.T_base_camera()), ZenohLink)
    monkeypatch.setenv("RF_ZENOH_PASSWORD", "secret")
    assert link.session_config()["transport"]["auth"]["usrpwd"] == {"user": "operator", "password": "secret"}
    for name, endpoint in (("robot_site_router.json5", "tls/operator.example.org:7443"), ("operator_site.json5", "tls/0.0.0.0:7443")):
        router = zenoh.Config.from_file(str(configs / "zenoh" / name))
        assert json.loads(router.get_json("mode")) == "router"
        assert endpoint in json.loads(router.get_json("connect/endpoints")) + json.loads(router.get_json("listen/endpoints"))
        assert json.loads(router.get_json("transport/link/tls/enable_mtls")) is True


def test_rf_serve_with_a_zenoh_robot_reaches_link_up_and_fuses(router, robots, fixtures_dir) -> None:
    from server.auth import AuthPolicy
    from server.runtime import Runtime
    from server.threaded import ThreadedServer

    robots("--mode", "client", "--connect", router, "--token", TOKEN, "--camera-hz", "10")
    config = parse_config({
        "link": {"type": "zenoh", "connect": [router], "liveliness_key": TOKEN, **CAMERA},
        "scene": {"enabled": False}, "localise": {"enabled": False},
    }, TESTS)
    served = ThreadedServer(Runtime(config, with_viewer=False), AuthPolicy(None, loopback=True))
    try:
        state = lambda: served.http.get("/api/v1/state").json()  # noqa: E731
        wait_for(lambda: state()["link_state"] == "connected", 20.0, "link up in the served state")
        wait_for(lambda: state()["frames"]["frames_fused"] >= 20, 40.0, "frames fused by the server")
        s = state()
        assert s["uplink"]["transport"].startswith("zenoh compressedDepth rvl")
        print(f"served: fused {s['frames']['rate_hz']} Hz from a 10 Hz Zenoh robot, uplink {s['uplink']}")
    finally:
        served.close()


EXIT_SCRIPT = """
import subprocess, sys, time
from rf.links.zenoh_link import ZenohLink, ZenohLinkConfig
robot = subprocess.Popen([sys.executable, "-m", "peers.zenoh_robot", "--listen", sys.argv[1], "--fixtures", sys.argv[2],
                          "--camera-hz", "30"], cwd=sys.argv[3], stdout=subprocess.PIPE, text=True)
robot.stdout.readline()
link = ZenohLink(ZenohLinkConfig(mode="peer", connect=[sys.argv[1]], depth_topic="/camera/depth/compressedDepth",
                                 color_topic="/camera/color/compressed", camera_info_topic="/camera/depth/camera_info"))
link.start()
time.sleep(3.0)
link.close()
robot.kill()
"""


def test_a_process_with_a_streaming_link_exits_cleanly(fixtures_dir) -> None:
    # Such runs once aborted at exit (rc 134, "FATAL: exception not rethrown", 7 of 10 runs within
    # ten minutes on a loaded machine), then no more, with or without the link's own camera decode
    # thread: the cause is not pinned down, so this guards the exit status `rf serve` must keep.
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    run = subprocess.run([sys.executable, "-c", EXIT_SCRIPT, endpoint, str(fixtures_dir), str(TESTS)], capture_output=True,
                         text=True, timeout=120, env={**os.environ, "PYTHONPATH": f"{TESTS.parent}{os.pathsep}{TESTS}"})
    assert run.returncode == 0, run.stderr[-2000:]
