"""TeleopArbiter unit tests: a fake clock and a link that records what it is handed."""

from __future__ import annotations

import math

import pytest

from rf.links.base import LinkState, VelocityCommand
from rf.robot import CommandRejected, EStopLatched, LeaseError, LinkUnavailable, TeleopArbiter, TeleopConfig
from rf.robot.arbiter import apply_dead_zone, ramp
from support import RecordingLink


class FakeClock:
    def __init__(self) -> None:
        self.now_s = 100.0

    def __call__(self) -> float:
        return self.now_s

    def advance(self, dt_s: float) -> None:
        self.now_s += dt_s


@pytest.fixture
def rig():
    link = RecordingLink()
    link.start()
    clock = FakeClock()
    config = TeleopConfig()
    arbiter = TeleopArbiter(link, config, clock=clock)
    lease = arbiter.acquire_lease("tester")
    return link, clock, arbiter, lease.lease_id, config


def run_ticks(arbiter: TeleopArbiter, clock: FakeClock, n: int) -> VelocityCommand:
    out = VelocityCommand.zero()
    for _ in range(n):
        clock.advance(arbiter.config.tick_s)
        out = arbiter.tick()
    return out


def test_dead_zone_and_rescale() -> None:
    assert apply_dead_zone(0.05, 0.1) == 0.0
    assert apply_dead_zone(-0.1, 0.1) == 0.0
    assert apply_dead_zone(1.0, 0.1) == 1.0
    assert apply_dead_zone(-1.0, 0.1) == -1.0
    assert apply_dead_zone(0.55, 0.1) == pytest.approx(0.5)


def test_ramp_speeds_up_by_steps_and_stops_at_once() -> None:
    assert ramp(0.0, 0.05, 0.005) == pytest.approx(0.005)
    assert ramp(0.048, 0.05, 0.005) == pytest.approx(0.05)
    assert ramp(0.05, 0.0, 0.005) == 0.0
    assert ramp(0.05, 0.02, 0.005) == pytest.approx(0.02)
    assert ramp(0.05, -0.05, 0.005) == pytest.approx(-0.005)  # reversal passes through zero


def test_ramp_reaches_cap_in_expected_ticks(rig) -> None:
    link, clock, arbiter, lease_id, config = rig
    outputs = []
    for _ in range(12):
        arbiter.set_joystick(lease_id, 1.0, 0.0, deadman=True)
        outputs.append(run_ticks(arbiter, clock, 1).linear_mps)
    # 0.05 m/s cap at 0.005 m/s per tick: 10 ticks to full speed, never above the cap.
    assert outputs[0] == pytest.approx(0.005)
    assert outputs[9] == pytest.approx(config.max_linear_mps)
    assert max(outputs) == pytest.approx(config.max_linear_mps)
    assert all(b - a <= config.ramp_linear_mps_per_tick + 1e-12 for a, b in zip(outputs, outputs[1:]))


def test_forwarded_inputs_ramp_by_time_not_by_output_count(rig) -> None:
    """Inputs forwarded between ticks (a 60 Hz joystick over a 30 Hz tick) accelerate no faster."""
    link, clock, arbiter, lease_id, config = rig
    arbiter.set_joystick(lease_id, 1.0, 0.0, deadman=True)
    run_ticks(arbiter, clock, 1)  # first output: one full step
    for _ in range(6):  # three tick periods in half-period outputs
        clock.advance(config.tick_s / 2)
        arbiter.set_joystick(lease_id, 1.0, 0.0, deadman=True)
        out = arbiter.tick()
    assert out.linear_mps == pytest.approx(4 * config.ramp_linear_mps_per_tick)


def test_a_too_low_output_ceiling_is_refused() -> None:
    with pytest.raises(ValueError, match="max_output_hz"):
        TeleopConfig(rate_hz=50.0, max_output_hz=40.0)


def test_angular_cap_and_dead_zone(rig) -> None:
    link, clock, arbiter, lease_id, config = rig
    for _ in range(30):
        arbiter.set_joystick(lease_id, 0.08, -1.0, deadman=True)
        out = run_ticks(arbiter, clock, 1)
    assert out.linear_mps == 0.0  # inside the dead zone
    assert out.angular_rps == pytest.approx(-config.max_angular_rps)


def test_watchdog_zero_within_one_tick(rig) -> None:
    link, clock, arbiter, lease_id, config = rig
    for _ in range(15):
        arbiter.set_joystick(lease_id, 1.0, 0.0, deadman=True)
        run_ticks(arbiter, clock, 1)
    assert link.sent[-1].linear_mps > 0
    # Input stops; just inside the watchdog the robot still moves, the first tick past it is zero.
    clock.advance(config.watchdog_s - config.tick_s * 1.5)
    assert arbiter.tick().linear_mps > 0
    clock.advance(config.tick_s)
    assert arbiter.tick().is_zero
    assert arbiter.state().reason == "stale"
    assert link.sent[-1].is_zero


def test_deadman_released_is_zero(rig) -> None:
    link, clock, arbiter, lease_id, _ = rig
    for _ in range(5):
        arbiter.set_joystick(lease_id, 1.0, 0.0, deadman=True)
        run_ticks(arbiter, clock, 1)
    arbiter.set_joystick(lease_id, 1.0, 0.0, deadman=False)
    assert run_ticks(arbiter, clock, 1).is_zero
    assert arbiter.state().reason == "deadman"


def test_fixed_rate_output_without_input(rig) -> None:
    link, clock, arbiter, _, _ = rig
    run_ticks(arbiter, clock, 7)
    assert len(link.sent) == 7 and all(c.is_zero for c in link.sent)


def test_second_client_cannot_drive(rig) -> None:
    link, clock, arbiter, lease_id, _ = rig
    with pytest.raises(LeaseError, match="held by 'tester'"):
        arbiter.acquire_lease("intruder")
    with pytest.raises(LeaseError):
        arbiter.set_joystick("not-the-lease", 1.0, 0.0, deadman=True)
    with pytest.raises(LeaseError):
        arbiter.set_velocity(None, 0.01, 0.0, 0.2)
    assert run_ticks(arbiter, clock, 3).is_zero


def test_lease_expires_when_holder_quiet(rig) -> None:
    link, clock, arbiter, lease_id, config = rig
    clock.advance(config.lease_timeout_s + 0.01)
    assert arbiter.lease_holder is None
    with pytest.raises(LeaseError, match="no drive lease"):
        arbiter.set_joystick(lease_id, 1.0, 0.0, deadman=True)
    other = arbiter.acquire_lease("next")
    arbiter.set_joystick(other.lease_id, 1.0, 0.0, deadman=True)
    assert run_ticks(arbiter, clock, 1).linear_mps > 0


def test_input_keeps_lease_alive(rig) -> None:
    link, clock, arbiter, lease_id, config = rig
    for _ in range(int(2 * config.lease_timeout_s / 0.1)):
        clock.advance(0.1)
        arbiter.set_joystick(lease_id, 0.0, 0.0, deadman=True)
    assert arbiter.lease_holder == "tester"


def test_estop_latches_until_reset(rig) -> None:
    link, clock, arbiter, lease_id, _ = rig
    for _ in range(5):
        arbiter.set_joystick(lease_id, 1.0, 0.0, deadman=True)
        run_ticks(arbiter, clock, 1)
    arbiter.estop("test")
    assert link.sent[-1].is_zero
    with pytest.raises(EStopLatched):
        arbiter.set_joystick(lease_id, 1.0, 0.0, deadman=True)
    assert run_ticks(arbiter, clock, 3).is_zero
    arbiter.reset_estop()
    assert run_ticks(arbiter, clock, 1).is_zero  # no motion resumes without fresh input
    arbiter.set_joystick(lease_id, 1.0, 0.0, deadman=True)
    assert run_ticks(arbiter, clock, 1).linear_mps > 0


def test_rest_velocity_rejected_beyond_caps_not_clamped(rig) -> None:
    link, clock, arbiter, lease_id, config = rig
    for bad in (config.max_linear_mps * 1.01, math.nan, math.inf):
        with pytest.raises(CommandRejected):
            arbiter.set_velocity(lease_id, bad, 0.0, 0.2)
    with pytest.raises(CommandRejected, match="lifetime_s"):
        arbiter.set_velocity(lease_id, 0.01, 0.0, config.max_command_lifetime_s + 1)
    with pytest.raises(CommandRejected):
        arbiter.set_joystick(lease_id, 1.5, 0.0, deadman=True)
    assert run_ticks(arbiter, clock, 2).is_zero


def test_rest_velocity_lifetime(rig) -> None:
    link, clock, arbiter, lease_id, _ = rig
    arbiter.set_velocity(lease_id, 0.02, 0.1, lifetime_s=0.2)
    out = run_ticks(arbiter, clock, 1)
    assert out.linear_mps == pytest.approx(0.005) and out.angular_rps == pytest.approx(0.05)
    clock.advance(0.25)
    assert arbiter.tick().is_zero


def test_link_reconnect_zeroes_and_forgets_input(rig) -> None:
    link, clock, arbiter, lease_id, _ = rig
    for _ in range(5):
        arbiter.set_joystick(lease_id, 1.0, 0.0, deadman=True)
        run_ticks(arbiter, clock, 1)
    link._set_status(LinkState.DISCONNECTED, "cable")
    with pytest.raises(LinkUnavailable, match="disconnected"):
        arbiter.set_joystick(lease_id, 1.0, 0.0, deadman=True)
    assert arbiter.tick().is_zero  # LinkDown inside the tick is absorbed
    link._set_status(LinkState.CONNECTED, reconnected=True)
    assert run_ticks(arbiter, clock, 1).is_zero
    assert link.sent[-1].is_zero


def test_client_gone_releases_and_stops(rig) -> None:
    link, clock, arbiter, lease_id, _ = rig
    arbiter.set_joystick(lease_id, 1.0, 0.0, deadman=True)
    run_ticks(arbiter, clock, 1)
    arbiter.client_gone(lease_id)
    assert arbiter.lease_holder is None
    assert run_ticks(arbiter, clock, 1).is_zero


def test_lowered_caps_apply_and_cannot_exceed_config(rig) -> None:
    link, clock, arbiter, lease_id, config = rig
    arbiter.set_caps(0.02, 0.2)
    for _ in range(20):
        arbiter.set_joystick(lease_id, 1.0, 1.0, deadman=True)
        out = run_ticks(arbiter, clock, 1)
    assert out.linear_mps == pytest.approx(0.02) and out.angular_rps == pytest.approx(0.2)
    with pytest.raises(CommandRejected):
        arbiter.set_caps(config.max_linear_mps * 2, 0.2)
    assert arbiter.caps == (0.02, 0.2)


class ExplodingLink(RecordingLink):
    def send_velocity(self, command: VelocityCommand) -> None:
        if not command.is_zero:
            raise OSError("serial port vanished")
        super().send_velocity(command)


def test_exception_in_link_sends_zero() -> None:
    link = ExplodingLink()
    link.start()
    clock = FakeClock()
    arbiter = TeleopArbiter(link, TeleopConfig(), clock=clock)
    lease = arbiter.acquire_lease("t")
    arbiter.set_joystick(lease.lease_id, 1.0, 0.0, deadman=True)
    run_ticks(arbiter, clock, 1)
    assert link.sent and link.sent[-1].is_zero
    assert arbiter.state().send_failures == 1
    assert run_ticks(arbiter, clock, 1).is_zero  # the input was dropped


def test_thread_runs_at_fixed_rate_and_close_sends_zero() -> None:
    import time

    link = RecordingLink()
    link.start()
    arbiter = TeleopArbiter(link, TeleopConfig(rate_hz=50))
    arbiter.start()
    deadline = time.monotonic() + 5.0
    while len(link.sent) < 5 and time.monotonic() < deadline:
        time.sleep(0.01)
    arbiter.close()
    assert len(link.sent) >= 5
    assert link.sent[-1].is_zero


def test_config_rejects_bad_values() -> None:
    from pydantic import ValidationError

    with pytest.raises(ValidationError):
        TeleopConfig(max_linear_mps=0.5)  # beyond the Burger
    with pytest.raises(ValidationError):
        TeleopConfig(rate_hz=5)
    with pytest.raises(ValidationError):
        TeleopConfig(unknown=1)
