"""OpenCR serial link against a simulated board on a pty."""

from __future__ import annotations

import contextlib
import math
import os
import pathlib
import threading
import time
from typing import Iterator

import numpy as np
import pytest
import serial

from conftest import require
from peers.opencr_board import SimulatedOpencr
from rf.frames import yaw_of
from rf.links import dynamixel as dxl
from rf.links.base import LinkDown, LinkState, Odometry, VelocityCommand
from rf.links.diff_drive_odometry import DiffDriveOdometry
from rf.links.opencr import OpencrLink, OpencrLinkConfig, imu_yaw_rad, to_centi_units, velocity_block
from support import wait_for

require("a pseudo-terminal", hasattr(os, "openpty"), "needs os.openpty (POSIX)")


@pytest.fixture
def port_path(tmp_path: pathlib.Path) -> str:
    return str(tmp_path / "ttyOPENCR")


@pytest.fixture
def board(port_path: str) -> Iterator[SimulatedOpencr]:
    b = SimulatedOpencr(port_path)
    yield b
    b.unplug()


def make_link(port_path: str, **overrides: object) -> OpencrLink:
    cfg = OpencrLinkConfig(port=port_path, reconnect_min_s=0.05, reconnect_max_s=0.2, **overrides)
    return OpencrLink(cfg)


@contextlib.contextmanager
def connected_link(port_path: str, **overrides: object) -> Iterator[tuple[OpencrLink, list]]:
    """`make_link`'s link, started and connected, and every event it publishes; closed on exit."""
    lk = make_link(port_path, **overrides)
    events = []
    lk.events.subscribe(events.append)
    lk.start()
    try:
        wait_for(lambda: lk.connected)
        yield lk, events
    finally:
        lk.close()


@pytest.fixture
def link(port_path: str, board: SimulatedOpencr) -> Iterator[OpencrLink]:
    lk = make_link(port_path)
    lk.start()
    wait_for(lambda: lk.connected, what="link connected")
    yield lk
    lk.close()


@pytest.mark.parametrize(
    "value, units",
    [(0.0149, 1), (0.015, 2), (0.0151, 2), (-0.0149, -1), (-0.015, -2), (0.145, 15), (0.21, 21), (2.63, 263), (0.004, 0), (-0.0, 0)],
)
def test_centi_units_round_half_away_from_zero(value: float, units: int) -> None:
    assert to_centi_units(value) == units


def test_non_finite_velocity_is_refused() -> None:
    with pytest.raises(ValueError, match="finite"):
        velocity_block(VelocityCommand(math.nan, 0.0))


def test_connect_enables_torque_heartbeats_and_zero_first(link: OpencrLink, board: SimulatedOpencr) -> None:
    assert board.read_table(149, "<B") == (1,)
    assert board.cmd_writes and board.cmd_writes[0][1] == (0, 0, 0, 0, 0, 0)
    # The heartbeat keeps coming: three more beats arrive (every 100 ms; the generous deadline only
    # absorbs scheduling stalls of a loaded machine, the period itself is checked by the board's
    # 500 ms stop in test_stopped_link_stops_heartbeat_and_board_stops_wheels).
    before = board.heartbeat_writes
    wait_for(lambda: board.heartbeat_writes - before >= 3, timeout_s=3.0, what="three more heartbeats")


def test_imu_yaw_and_unusable_quaternions() -> None:
    half = 0.35
    assert imu_yaw_rad(np.array([math.cos(half), 0.0, 0.0, math.sin(half)], np.float32)) == pytest.approx(0.7, abs=1e-6)
    assert imu_yaw_rad(np.array([2 * math.cos(half), 0.0, 0.0, 2 * math.sin(half)])) == pytest.approx(0.7)  # scale-free
    assert imu_yaw_rad(np.zeros(4, np.float32)) is None  # an IMU not yet initialised: heading from the wheels
    assert imu_yaw_rad(np.array([math.nan, 0.0, 0.0, 0.0])) is None


def test_commands_arrive_rounded(link: OpencrLink, board: SimulatedOpencr) -> None:
    for linear, angular in [(0.0149, -0.015), (0.015, 0.0149), (-0.015, 1.005)]:
        link.send_velocity(VelocityCommand(linear, angular))
    got = [w for _, w in board.cmd_writes[-3:]]
    assert got == [(1, 0, 0, 0, 0, -2), (2, 0, 0, 0, 0, 1), (-2, 0, 0, 0, 0, 101)]


def test_odometry_follows_the_board_ground_truth(link: OpencrLink, board: SimulatedOpencr) -> None:
    samples: list[Odometry] = []
    link.odometry.subscribe(samples.append)
    script = [(0.2, 0.0, 0.5), (0.1, 1.0, 0.6), (0.15, -2.0, 0.4), (0.0, 1.5, 0.3)]
    for linear, angular, seconds in script:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            link.send_velocity(VelocityCommand(linear, angular))
            time.sleep(0.05)
    link.send_velocity(VelocityCommand.zero())
    time.sleep(0.3)  # let the robot stop and the link read it twice more
    truth = board.ground_truth()
    last = samples[-1]
    x, y, _ = last.T_odom_base.translation()
    # Bound: encoder ticks quantise a wheel to 2π/4096 rad (25 µm of travel) and the IMU yaw is
    # float32; midpoint integration at 20 Hz on ≤2 rad/s arcs adds < 1 mm here.
    assert math.hypot(x - truth.x_m, y - truth.y_m) < 0.005
    assert abs(math.remainder(yaw_of(last.T_odom_base) - truth.yaw_rad, 2 * math.pi)) < 0.01
    assert math.hypot(truth.x_m, truth.y_m) > 0.1  # the drive really moved the robot


def test_wheel_only_odometry(port_path: str, board: SimulatedOpencr) -> None:
    lk = make_link(port_path, odometry_yaw="wheels")
    samples: list[Odometry] = []
    lk.odometry.subscribe(samples.append)
    lk.start()
    try:
        wait_for(lambda: lk.connected)
        end = time.monotonic() + 0.6
        while time.monotonic() < end:
            lk.send_velocity(VelocityCommand(0.1, 1.0))
            time.sleep(0.05)
        lk.send_velocity(VelocityCommand.zero())
        time.sleep(0.25)
    finally:
        lk.close()
    truth = board.ground_truth()
    assert abs(math.remainder(yaw_of(samples[-1].T_odom_base) - truth.yaw_rad, 2 * math.pi)) < 0.01


def test_battery_voltage(link: OpencrLink) -> None:
    got = []
    link.battery.subscribe(got.append)
    link.config.battery_period_s = 0.05
    wait_for(lambda: bool(got), what="battery reading")
    assert got[0].voltage_v == pytest.approx(12.0)


def test_corrupted_reply_is_rejected_and_survived(port_path: str, board: SimulatedOpencr) -> None:
    # A long response timeout so that, even on a loaded machine, the bad reply lands inside its
    # request's window (a late one would be flushed as stale instead of parsed).
    link = make_link(port_path, response_timeout_ms=1000)
    link.start()
    try:
        wait_for(lambda: link.connected)
        board.corrupt_next_replies(1)
        wait_for(lambda: link.crc_errors >= 1, what="the link to see the bad CRC")
        wait_for(lambda: link.timeouts >= 1, what="the corrupted reply not to count as an answer")
        assert link.connected
        link.send_velocity(VelocityCommand(0.05, 0.0))
        assert board.cmd_writes[-1][1][0] == 5
    finally:
        link.close()


def test_corrupted_request_is_rejected_by_the_board(link: OpencrLink, board: SimulatedOpencr, port_path: str) -> None:
    bad = bytearray(dxl.encode_write(200, 150, velocity_block(VelocityCommand(0.2, 0.0))))
    bad[-2] ^= 0x55
    with serial.Serial(port_path, 1_000_000, timeout=0.1) as intruder:
        intruder.write(bytes(bad))
        intruder.flush()
    wait_for(lambda: board.crc_errors >= 1, what="the board to see the bad CRC")
    assert all(w[0] != 20 for _, w in board.cmd_writes)  # never applied
    link.send_velocity(VelocityCommand(0.03, 0.0))
    assert board.cmd_writes[-1][1][0] == 3


def test_stopped_link_stops_heartbeat_and_board_stops_wheels(port_path: str, board: SimulatedOpencr) -> None:
    lk = make_link(port_path)
    lk.start()
    wait_for(lambda: lk.connected)
    lk.send_velocity(VelocityCommand(0.1, 0.0))
    wait_for(lambda: board.ground_truth().linear_mps > 0, what="the robot to move")
    # A crashed process: the I/O thread dies without commanding zero. Simulate by stopping the
    # thread and leaving the last command on the board.
    lk._stop.set()
    lk._thread.join(timeout=2.0)  # the heartbeat stops with the thread
    beats = board.heartbeat_writes
    wait_for(lambda: board.ground_truth().linear_mps == 0.0, timeout_s=2.0, what="the board to stop the wheels")
    assert board.heartbeat_writes == beats  # a dead link sends no heartbeat
    assert board.heartbeat_stops == 1
    # Measured on the board's clock from the last beat it saw (wall-clock bounds would flake on a
    # loaded machine): the 500 ms rule, then promptly (a 5 ms physics step, plus jitter).
    assert 0.5 <= board.last_heartbeat_stop_delay_s < 0.8
    lk._close_port()


def test_close_commands_zero(link: OpencrLink, board: SimulatedOpencr) -> None:
    link.send_velocity(VelocityCommand(0.1, 0.5))
    link.close()
    assert board.cmd_writes[-1][1] == (0, 0, 0, 0, 0, 0)
    assert link.status.state is LinkState.CLOSED
    with pytest.raises(LinkDown):
        link.send_velocity(VelocityCommand(0.1, 0.0))


def test_unplug_is_reported_and_a_new_board_at_the_same_path_is_picked_up(port_path: str) -> None:
    first = SimulatedOpencr(port_path)
    lk = make_link(port_path)
    states: list[LinkState] = []
    lk.status_changed.subscribe(lambda s: states.append(s.state))
    lk.start()
    second = None
    try:
        wait_for(lambda: lk.connected)
        lk.send_velocity(VelocityCommand(0.1, 0.0))
        first.unplug()
        wait_for(lambda: lk.status.state is LinkState.DISCONNECTED, what="the link to report the unplug")
        assert port_path in lk.status.detail
        with pytest.raises(LinkDown, match="not connected"):
            lk.send_velocity(VelocityCommand(0.1, 0.0))
        second = SimulatedOpencr(port_path)
        wait_for(lambda: lk.connected, what="the link to reconnect to the new board")
        assert lk.status.reconnects == 1
        assert second.read_table(149, "<B") == (1,)  # torque on again
        assert second.cmd_writes[0][1] == (0, 0, 0, 0, 0, 0)  # zero first on the new board
        wait_for(lambda: second.heartbeat_writes >= 2, what="heartbeat on the new board")
        lk.send_velocity(VelocityCommand(0.05, 0.0))
        assert second.cmd_writes[-1][1][0] == 5
    finally:
        lk.close()
        if second is not None:
            second.unplug()
    assert LinkState.DISCONNECTED in states


def test_wrong_model_number_is_refused_with_the_port_named(port_path: str) -> None:
    impostor = SimulatedOpencr(port_path, model_number=0x0406)  # an XM430, say
    lk = make_link(port_path)
    events = []
    lk.events.subscribe(events.append)
    lk.start()
    try:
        wait_for(lambda: lk.status.state is LinkState.DISCONNECTED and "refusing" in lk.status.detail)
        assert port_path in lk.status.detail and "0x0406" in lk.status.detail and "0x5000" in lk.status.detail
        assert events and events[0].kind == "refused"
        with pytest.raises(LinkDown):
            lk.send_velocity(VelocityCommand(0.1, 0.0))
        assert impostor.read_table(149, "<B") == (0,)  # never touched: no torque
        assert not impostor.cmd_writes
    finally:
        lk.close()
        impostor.unplug()


def test_missing_port_is_reported(port_path: str) -> None:
    lk = make_link(port_path)
    lk.start()
    try:
        wait_for(lambda: lk.status.state is LinkState.DISCONNECTED)
        assert port_path in lk.status.detail
    finally:
        lk.close()


def test_odometry_integrator_handles_the_int32_wrap() -> None:
    odo = DiffDriveOdometry()
    near_max = 2**31 - 100
    odo.update(0.0, near_max, near_max)
    out = odo.update(0.1, -(2**31) + 100, -(2**31) + 100)  # +200 ticks on both wheels
    x, _, _ = out.T_odom_base.translation()
    assert x == pytest.approx(0.033 * 200 * 2 * math.pi / 4096)


def test_threads_do_not_leak(port_path: str, board: SimulatedOpencr) -> None:
    before = threading.active_count()
    lk = make_link(port_path)
    lk.start()
    wait_for(lambda: lk.connected)
    lk.close()
    assert threading.active_count() == before


def test_shipped_config_parses() -> None:
    from rf.config import load_config

    cfg = load_config(pathlib.Path(__file__).resolve().parent.parent / "configs" / "turtlebot3_opencr.yaml")
    assert isinstance(cfg.link, OpencrLinkConfig) and cfg.link.port == "/dev/ttyACM0" and cfg.link.baudrate == 1_000_000
    with pytest.raises(ValueError, match="heartbeat_ms"):
        OpencrLinkConfig(heartbeat_ms=600)  # would let the board's 500 ms stop fire while driving


def test_link_commands_zero_when_commands_stop_coming(port_path: str, board: SimulatedOpencr) -> None:
    with connected_link(port_path, command_timeout_ms=300) as (lk, events):
        lk.send_velocity(VelocityCommand(0.1, 0.0))  # … and then the arbiter falls silent
        wait_for(lambda: any(e.kind == "command_timeout" for e in events), what="the link's own stop")
        assert board.cmd_writes[-1][1] == (0, 0, 0, 0, 0, 0)
        assert board.heartbeat_stops == 0  # the link stopped it, not the board's heartbeat check
        assert lk.connected


def test_a_zero_lost_on_the_way_to_the_board_is_sent_again(port_path: str, board: SimulatedOpencr) -> None:
    """The arbiter's zero goes unanswered (lost on the wire): the link keeps its watch on the last
    moving command and commands zero again itself, so the wheels stop."""
    with connected_link(port_path, command_timeout_ms=300) as (lk, _):
        lk.send_velocity(VelocityCommand(0.1, 0.0))
        wait_for(lambda: board.ground_truth().linear_mps > 0, what="the robot to move")
        board.lose_next_velocity_writes(1)
        timeouts = lk.timeouts
        lk.send_velocity(VelocityCommand.zero())  # unanswered: no error for the caller, counted
        assert lk.timeouts == timeouts + 1 and board.ground_truth().linear_mps > 0  # it did not arrive
        wait_for(lambda: board.ground_truth().linear_mps == 0.0, timeout_s=3.0, what="the zero sent again")
        assert board.cmd_writes[-1][1] == (0, 0, 0, 0, 0, 0) and board.heartbeat_stops == 0 and lk.connected


def test_the_links_own_zero_lost_on_the_way_is_sent_again(port_path: str, board: SimulatedOpencr) -> None:
    """The arbiter's zero and then the link's own stale-command zero both go unanswered: the watch
    stays armed until a zero is answered, so the link sends it again and the wheels stop (the
    board's heartbeat check never fires: the heartbeat keeps changing)."""
    with connected_link(port_path, command_timeout_ms=300) as (lk, events):
        lk.send_velocity(VelocityCommand(0.1, 0.0))
        wait_for(lambda: board.ground_truth().linear_mps > 0, what="the robot to move")
        board.lose_next_velocity_writes(2)
        lk.send_velocity(VelocityCommand.zero())  # lost; then the link's own zero is lost too
        wait_for(lambda: board.ground_truth().linear_mps == 0.0, timeout_s=3.0, what="the link's zero sent again")
        assert board.cmd_writes[-1][1] == (0, 0, 0, 0, 0, 0) and board.heartbeat_stops == 0 and lk.connected
        assert any(e.kind == "command_timeout" for e in events)


def test_a_board_that_stops_answering_is_reported_down_and_the_arbiter_zeroes(port_path: str,
                                                                              board: SimulatedOpencr) -> None:
    from rf.robot import TeleopArbiter, TeleopConfig

    lk = make_link(port_path)
    lk.start()
    arbiter = TeleopArbiter(lk, TeleopConfig())
    states = []
    lk.status_changed.subscribe(states.append)
    arbiter.start()
    try:
        wait_for(lambda: lk.connected)
        lease = arbiter.acquire_lease("pytest")
        deadline = time.monotonic() + 10

        def driving() -> bool:  # renewed input, as a console sends it
            arbiter.set_velocity(lease.lease_id, 0.05, 0.0, 0.3)
            return board.ground_truth().linear_mps > 0 or time.monotonic() > deadline

        wait_for(driving, what="the robot to move")
        board.go_silent()
        wait_for(lambda: lk.status.state is LinkState.DISCONNECTED, timeout_s=5.0, what="the link reported down")
        assert "unanswered" in next(s.detail for s in states if s.state is LinkState.DISCONNECTED)
        state = arbiter.state()
        assert state.command.is_zero and state.link_state is LinkState.DISCONNECTED
        wait_for(lambda: arbiter.state().reason == "link", what="the arbiter's zero for the link")
        writes = len(board.cmd_writes)
        board.go_silent(False)  # it answers again: reconnected, and it stays stopped (no stale input)
        wait_for(lambda: lk.connected, timeout_s=5.0, what="the link back")
        time.sleep(0.5)
        assert all(w == (0, 0, 0, 0, 0, 0) for _, w in board.cmd_writes[writes:])
        assert board.ground_truth().linear_mps == 0.0
    finally:
        arbiter.close()
        lk.close()
