"""OpenCR serial link against a simulated board on a pty."""

from __future__ import annotations

import contextlib
import math
import os
import pathlib
import re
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
from rf.links.opencr import OpencrError, OpencrLink, OpencrLinkConfig, imu_yaw_rad, to_centi_units, velocity_block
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
    assert imu_yaw_rad(np.array([0.5 * math.cos(half), 0.0, 0.0, 0.5 * math.sin(half)])) == pytest.approx(0.7)  # and shorter
    assert imu_yaw_rad(np.array([1.0, 0.0, 0.0, 0.0])) == 0.0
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
    odometry_stamps_s: list[float] = []
    link.odometry.subscribe(lambda odom: odometry_stamps_s.append(odom.stamp_s))
    got = []
    link.battery.subscribe(got.append)
    link.config.battery_period_s = 0.05
    wait_for(lambda: len(got) >= 2, what="two battery readings")
    assert got[0].voltage_v == pytest.approx(12.0)
    # Stamped like the odometry of the same state read (the second reading's read came after both
    # subscriptions, so its odometry is in the list).
    assert got[1].stamp_s in odometry_stamps_s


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


def test_the_port_is_opened_at_the_baud_rate_with_writes_that_time_out(link: OpencrLink) -> None:
    """A port that stops taking bytes (a hung USB hub) must not hold a caller's send_velocity, or the
    I/O thread, for long: a write gives up within 0.5 s (SerialTimeoutException, a SerialException:
    the link is reported lost). The board's own pty ignores the rate and never stops draining, so
    these are read off the open port."""
    port = link._port
    assert port.baudrate == link.config.baudrate == 1_000_000
    assert port.write_timeout is not None and 0 < port.write_timeout <= 0.5


def test_close_waits_for_the_io_thread_and_gives_up_on_a_stuck_one(link: OpencrLink) -> None:
    """A listener of the link's odometry (called on its I/O thread) does not return: close() waits
    for the thread (it has not returned half a second on) but not for ever (it gives up after its
    own 2 s), so a bug elsewhere cannot hang the server's shutdown."""
    inside, release = threading.Event(), threading.Event()

    def stuck_listener(_: Odometry) -> None:
        inside.set()
        assert release.wait(30)

    link.odometry.subscribe(stuck_listener)
    assert inside.wait(5)
    closer = threading.Thread(target=link.close)
    closer.start()
    closer.join(0.5)  # close() waits up to 2 s for the thread, so it cannot be done yet
    waited = closer.is_alive()
    closer.join(10)  # ... and no longer than that (10: a loaded machine's slack)
    gave_up = not closer.is_alive()
    release.set()
    closer.join(10)
    assert waited and gave_up and link.status.state is LinkState.CLOSED
    wait_for(lambda: "opencr-link" not in [t.name for t in threading.enumerate()], what="the I/O thread to end")


class WatchedStop(threading.Event):
    """The link's stop event, keeping how long each wait on it was allowed to last."""

    def __init__(self) -> None:
        super().__init__()
        self.waits_s: list[float | None] = []

    def wait(self, timeout: float | None = None) -> bool:
        self.waits_s.append(timeout)
        return super().wait(timeout)


def test_reconnect_attempts_back_off_doubling_up_to_reconnect_max_s(port_path: str) -> None:
    """No port: the waits between attempts double from reconnect_min_s and stay at reconnect_max_s."""
    lk = OpencrLink(OpencrLinkConfig(port=port_path, reconnect_min_s=0.01, reconnect_max_s=0.08))
    lk._stop = stop = WatchedStop()
    lk.start()
    try:
        wait_for(lambda: len(stop.waits_s) >= 6, what="six attempts")
    finally:
        lk.close()
    assert stop.waits_s[:6] == [0.01, 0.02, 0.04, 0.08, 0.08, 0.08]  # (doubling is exact in binary)


def test_close_commands_zero(link: OpencrLink, board: SimulatedOpencr, port_path: str) -> None:
    io_thread = next(t for t in threading.enumerate() if t.name == "opencr-link")
    assert io_thread.daemon  # an unclosed link never holds the process open
    assert link.timeouts == 0  # a healthy board answered every request so far
    link.send_velocity(VelocityCommand(0.1, 0.5))
    link.close()
    assert board.cmd_writes[-1][1] == (0, 0, 0, 0, 0, 0)
    # Every write at 150 is the 24-byte block alone: one byte more would set profile acceleration (174).
    assert board.cmd_write_lengths and set(board.cmd_write_lengths) == {24}
    assert link.status.state is LinkState.CLOSED and link.status.detail == f"was {port_path}"
    # close() returns once the I/O thread is gone, not while it may still be using the port.
    assert "opencr-link" not in [t.name for t in threading.enumerate()]
    with pytest.raises(LinkDown, match=re.escape(f"OpenCR on {port_path} is not connected (was {port_path})")):
        link.send_velocity(VelocityCommand(0.1, 0.0))


def test_unplug_is_reported_and_a_new_board_at_the_same_path_is_picked_up(port_path: str) -> None:
    first = SimulatedOpencr(port_path)
    lk = make_link(port_path)
    states: list[LinkState] = []
    details: list[tuple[LinkState, str]] = []
    lk.status_changed.subscribe(lambda s: (states.append(s.state), details.append((s.state, s.detail))))
    lk.start()
    second = None
    try:
        wait_for(lambda: lk.connected)
        lk.send_velocity(VelocityCommand(0.1, 0.0))
        first.unplug()
        wait_for(lambda: lk.status.state is LinkState.DISCONNECTED, what="the link to report the unplug")
        # First "<port> lost: <the port error>" (the error's own words), then the failed reopenings.
        lost = next(d for state, d in details if state is LinkState.DISCONNECTED)
        assert lost.startswith(f"{port_path} lost: ") and lost != f"{port_path} lost: None", lost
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


@pytest.mark.parametrize("model", [0x0406, 0x9000])  # an XM430, say; a model number with its top bit set
def test_wrong_model_number_is_refused_with_the_port_named(port_path: str, model: int) -> None:
    impostor = SimulatedOpencr(port_path, model_number=model)
    lk = make_link(port_path)
    events = []
    lk.events.subscribe(events.append)
    t0 = time.time()
    lk.start()
    try:
        wait_for(lambda: lk.status.state is LinkState.DISCONNECTED and "refusing" in lk.status.detail)
        assert port_path in lk.status.detail and f"0x{model:04x}" in lk.status.detail and "0x5000" in lk.status.detail
        assert events and events[0].kind == "refused" and events[0].message == lk.status.detail
        assert events[0].data == {"port": port_path, "model_number": model} and t0 <= events[0].stamp_s <= time.time()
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
        assert board.cmd_writes[-1][1] == (0, 0, 0, 0, 0, 0) and set(board.cmd_write_lengths) == {24}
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


def test_the_heading_is_the_imus_when_configured_and_the_wheels_otherwise(port_path: str, board: SimulatedOpencr) -> None:
    """The IMU turns 0.5 rad while the wheels stand still (they would have slipped): odometry with
    odometry_yaw='imu' turns with it, with 'wheels' it does not."""
    for source, expected_yaw_rad in (("imu", 0.5), ("wheels", 0.0)):
        with connected_link(port_path, odometry_yaw=source) as (lk, _):
            samples: list[Odometry] = []
            lk.odometry.subscribe(samples.append)
            wait_for(lambda: len(samples) >= 2, what="odometry")
            board.offset_imu_yaw(0.5)
            wait_for(lambda: len(samples) >= 6, what="odometry after the IMU turned")
            assert yaw_of(samples[-1].T_odom_base) == pytest.approx(expected_yaw_rad, abs=1e-4), source
            board.offset_imu_yaw(0.0)


def test_state_is_read_at_read_hz_stamped_now_and_the_heartbeat_beats_at_its_period(port_path: str,
                                                                                    board: SimulatedOpencr) -> None:
    """At read_hz = 5 the odometry stamps are 0.2 s apart (a late thread makes them later, never
    sooner) and within the read's round trip of the wall clock; at heartbeat_ms = 100 no more than
    about 10 beats a second reach the board (a loaded host only ever makes fewer)."""
    with connected_link(port_path, read_hz=5.0, heartbeat_ms=100) as (lk, _):
        samples: list[Odometry] = []
        lk.odometry.subscribe(samples.append)
        beats, t0 = board.heartbeat_writes, time.monotonic()
        wait_for(lambda: len(samples) >= 8, timeout_s=10.0, what="eight state reads")
        beats_per_s = (board.heartbeat_writes - beats) / (time.monotonic() - t0)
        assert abs(samples[-1].stamp_s - time.time()) < 0.5  # stamped in wall-clock seconds, now
        gaps_s = np.diff([s.stamp_s for s in samples])
        assert gaps_s.min() > 0.15, gaps_s  # not read faster than read_hz
        assert np.median(gaps_s) < 0.3, gaps_s  # nor at half of it
        assert beats_per_s < 13, beats_per_s


def test_a_silent_board_is_down_after_failures_before_down_unanswered_requests(port_path: str,
                                                                               board: SimulatedOpencr) -> None:
    """Only the I/O thread asks (nothing is driving): the fifth unanswered request in a row, not the sixth, reports it down."""
    with connected_link(port_path, failures_before_down=5) as (lk, _):
        statuses, timeouts_then = [], []
        lk.status_changed.subscribe(lambda s: (statuses.append(s), timeouts_then.append(lk.timeouts)))
        timeouts = lk.timeouts
        board.go_silent()
        wait_for(lambda: lk.status.state is LinkState.DISCONNECTED, timeout_s=5.0, what="the link reported down")
        assert statuses[0].detail == f"{port_path} lost: {port_path}: 5 requests in a row went unanswered"
        assert timeouts_then[0] == timeouts + 5  # five counted, and no answer before them counted as one


def test_an_error_reply_names_the_port_and_the_boards_error(link: OpencrLink, board: SimulatedOpencr,
                                                            port_path: str) -> None:
    with pytest.raises(OpencrError, match=re.escape(f"{port_path}: device 200 reports ")):
        link._write(0, b"\x00")  # the model number is read-only: the board answers with an error byte
    assert link.connected  # an error reply is an answer: the link stays up


@pytest.mark.parametrize("how", ["unplugged", "closed"])
def test_a_port_that_fails_under_a_command_is_reported_lost_and_the_command_refused(port_path: str,
                                                                                   board: SimulatedOpencr, how: str) -> None:
    """The caller's own write finds the port gone, unplugged or already closed (the I/O thread
    stopped first, so the caller is the one to see it): LinkDown naming the port and its error,
    and the link reported lost."""
    lk = make_link(port_path)
    lk.start()
    try:
        wait_for(lambda: lk.connected)
        lk._stop.set()
        lk._thread.join(timeout=2.0)  # still CONNECTED, port open, nobody else on it
        if how == "closed":
            lk._close_port()
        else:
            board.unplug()
        with pytest.raises(LinkDown, match=re.escape(f"OpenCR on {port_path} vanished: ")) as down:
            lk.send_velocity(VelocityCommand(0.1, 0.0))
        cause = str(down.value.__cause__)
        assert cause and str(down.value).endswith(cause)
        if how == "closed":
            assert cause == f"{port_path} is not open"
        assert lk.status.state is LinkState.DISCONNECTED and lk.status.detail == f"{port_path} lost: {cause}"
    finally:
        lk._close_port()


def test_a_board_that_appears_late_and_loses_its_first_zero_is_retried_until_connected(port_path: str) -> None:
    """No device yet (several attempts, one status for them), then a board whose first velocity
    write (the zero on connect) is lost: that reason shown, then connected on the next attempt."""
    lk = make_link(port_path)  # reconnect_min_s 0.05, max 0.2
    statuses = []
    lk.status_changed.subscribe(statuses.append)
    lk.start()
    board = None
    try:
        wait_for(lambda: lk.status.state is LinkState.DISCONNECTED, what="the missing port reported")
        time.sleep(0.5)  # a few more attempts at 0.05 s, 0.1 s, 0.2 s, 0.2 s
        board = SimulatedOpencr(port_path, lose_velocity_writes=1)
        wait_for(lambda: lk.connected, timeout_s=5.0, what="the link to connect to the late board")
        assert [s.state for s in statuses] == [LinkState.CONNECTING, LinkState.DISCONNECTED, LinkState.DISCONNECTED,
                                               LinkState.CONNECTED], statuses
        assert statuses[0].detail == f"opening {port_path}" and statuses[3].detail == f"{port_path} model 0x5000"
        assert port_path in statuses[1].detail and "no answer" not in statuses[1].detail
        assert statuses[2].detail == f"no answer from {port_path}"
        assert statuses[3].reconnects == 0  # a first connection, not a reconnection
        assert board.cmd_writes[0][1] == (0, 0, 0, 0, 0, 0)
    finally:
        lk.close()
        if board is not None:
            board.unplug()


def test_a_board_that_does_not_answer_ping_is_reported_and_taken_once_it_does(port_path: str,
                                                                              board: SimulatedOpencr) -> None:
    board.go_silent()
    lk = make_link(port_path)
    lk.start()
    try:
        wait_for(lambda: lk.status.state is LinkState.DISCONNECTED, what="the silent board reported")
        assert lk.status.detail == f"{port_path}: no device 200 answers PING (is this an OpenCR with TurtleBot3 firmware?)"
        board.go_silent(False)
        wait_for(lambda: lk.connected, timeout_s=5.0, what="the link to connect once the board answers")
    finally:
        lk.close()
