"""TeleopArbiter unit tests: a fake clock and a link that records what it is handed."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from rf.links.base import LinkState, LinkStatus, VelocityCommand
from rf.robot import CommandRejected, EStopLatched, LeaseError, LinkUnavailable, TeleopArbiter, TeleopConfig
from rf.robot.arbiter import apply_dead_zone, ramp
from support import RecordingLink, wait_for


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
    arbiter.reset_estop(lease_id)
    assert run_ticks(arbiter, clock, 1).is_zero  # no motion resumes without fresh input
    arbiter.set_joystick(lease_id, 0.0, 0.0, deadman=False)  # let go, then press again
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


# ---------------------------------------------------------------------------------- safety core pins
def drive_until_steady(arbiter: TeleopArbiter, clock: FakeClock, lease_id: str, linear: float, angular: float,
                       ticks: int = 30) -> VelocityCommand:
    out = VelocityCommand.zero()
    for _ in range(ticks):
        arbiter.set_joystick(lease_id, linear, angular, deadman=True)
        out = run_ticks(arbiter, clock, 1)
    return out


@pytest.mark.parametrize("axis", ["linear", "angular"])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_joystick_refuses_non_finite_axes_itself(rig, axis: str, bad: float) -> None:
    """NaN passes the dead zone and the cap clamp turns it into full speed: the arbiter must refuse it."""
    link, clock, arbiter, lease_id, _ = rig
    taken = []
    arbiter.targets.subscribe(taken.append)
    linear, angular = (bad, 0.0) if axis == "linear" else (0.0, bad)
    with pytest.raises(CommandRejected, match=rf"^{axis}_axis must be a finite number in \[-1, 1\]"):
        arbiter.set_joystick(lease_id, linear, angular, deadman=True)
    assert taken == []
    assert run_ticks(arbiter, clock, 3).is_zero and arbiter.state().reason == "idle"


@pytest.mark.parametrize("linear, angular", [(1.01, 0.0), (-1.01, 0.0), (0.0, 1.01), (0.0, -1.01)])
def test_joystick_refuses_axes_beyond_one_both_signs(rig, linear: float, angular: float) -> None:
    link, clock, arbiter, lease_id, _ = rig
    with pytest.raises(CommandRejected, match="in \\[-1, 1\\]"):
        arbiter.set_joystick(lease_id, linear, angular, deadman=True)
    assert run_ticks(arbiter, clock, 2).is_zero


def test_full_axes_reach_exactly_the_caps_both_signs(rig) -> None:
    link, clock, arbiter, lease_id, config = rig
    for sign in (1.0, -1.0):
        out = drive_until_steady(arbiter, clock, lease_id, sign, -sign)
        assert out.linear_mps == pytest.approx(sign * config.max_linear_mps)
        assert out.angular_rps == pytest.approx(-sign * config.max_angular_rps)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_ramp_after_a_stall_rises_by_one_period_step_only(rig, sign: float) -> None:
    """A stall of several periods (GC pause, slow link write) earns one period's step, not the gap's."""
    link, clock, arbiter, lease_id, config = rig
    arbiter.set_joystick(lease_id, sign, sign, deadman=True)
    first = run_ticks(arbiter, clock, 1)
    assert first.linear_mps == pytest.approx(sign * config.ramp_linear_mps_per_tick)
    clock.advance(5 * config.tick_s)  # the output loop stalled for five periods
    arbiter.set_joystick(lease_id, sign, sign, deadman=True)
    after = arbiter.tick()
    assert after.linear_mps == pytest.approx(sign * 2 * config.ramp_linear_mps_per_tick)
    assert after.angular_rps == pytest.approx(sign * 2 * config.ramp_angular_rps_per_tick)


def test_two_outputs_at_the_same_instant_do_not_accelerate(rig) -> None:
    link, clock, arbiter, lease_id, config = rig
    arbiter.set_joystick(lease_id, 1.0, 1.0, deadman=True)
    first = run_ticks(arbiter, clock, 1)
    arbiter.set_joystick(lease_id, 1.0, 1.0, deadman=True)
    assert arbiter.tick() == first  # no time passed: no step earned


def test_first_output_earns_exactly_one_step(rig) -> None:
    link, clock, arbiter, lease_id, config = rig
    clock.advance(config.lease_timeout_s * 0.9)  # long idle before the first output ever
    arbiter.set_joystick(lease_id, -1.0, -1.0, deadman=True)
    out = arbiter.tick()
    assert out.linear_mps == pytest.approx(-config.ramp_linear_mps_per_tick)
    assert out.angular_rps == pytest.approx(-config.ramp_angular_rps_per_tick)


def test_link_drop_and_return_between_ticks_forgets_the_input(rig) -> None:
    """Down and up again with no tick in between: the robot must not resume the earlier motion."""
    link, clock, arbiter, lease_id, _ = rig
    assert drive_until_steady(arbiter, clock, lease_id, 1.0, 1.0, ticks=5).linear_mps > 0
    link._set_status(LinkState.DISCONNECTED, "wifi blip")
    assert arbiter.state().command.is_zero  # what the consoles show drops at once
    link._set_status(LinkState.CONNECTED, reconnected=True)
    clock.advance(0.001)  # still well inside the watchdog of the last input
    assert arbiter.tick().is_zero
    assert run_ticks(arbiter, clock, 3).is_zero and arbiter.state().reason == "idle"
    arbiter.set_joystick(lease_id, 1.0, 0.0, deadman=True)  # a fresh, deliberate input drives again
    assert run_ticks(arbiter, clock, 1).linear_mps > 0


def test_link_down_at_tick_time_is_zero_with_reason(rig) -> None:
    """The tick reads the link state itself, not only the status events."""
    link, clock, arbiter, lease_id, _ = rig
    drive_until_steady(arbiter, clock, lease_id, 1.0, 0.0, ticks=5)
    arbiter.set_joystick(lease_id, 1.0, 0.0, deadman=True)
    link._status = LinkStatus(LinkState.DISCONNECTED, "no event sent")
    clock.advance(arbiter.config.tick_s)
    assert arbiter.tick().is_zero and arbiter.state().reason == "link"


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_lowering_the_caps_limits_motion_at_once_both_signs_both_axes(rig, sign: float) -> None:
    link, clock, arbiter, lease_id, config = rig
    out = drive_until_steady(arbiter, clock, lease_id, sign, -sign)
    assert out.linear_mps == pytest.approx(sign * config.max_linear_mps)
    arbiter.set_caps(0.02, 0.2)
    clock.advance(config.tick_s)
    out = arbiter.tick()  # the held input was scaled by the old caps: the new ones still apply
    assert out.linear_mps == pytest.approx(sign * 0.02)
    assert out.angular_rps == pytest.approx(-sign * 0.2)
    out = drive_until_steady(arbiter, clock, lease_id, sign, -sign)  # and to fresh input
    assert out.linear_mps == pytest.approx(sign * 0.02)
    assert out.angular_rps == pytest.approx(-sign * 0.2)


@pytest.mark.parametrize("linear, angular", [(0.03, 0.0), (-0.03, 0.0), (0.0, 0.3), (0.0, -0.3)])
def test_rest_velocity_beyond_lowered_caps_is_refused_both_signs(rig, linear: float, angular: float) -> None:
    link, clock, arbiter, lease_id, _ = rig
    arbiter.set_caps(0.02, 0.2)
    with pytest.raises(CommandRejected, match="within ±0.2|within ±0.02"):
        arbiter.set_velocity(lease_id, linear, angular, 0.2)
    assert run_ticks(arbiter, clock, 2).is_zero


@pytest.mark.parametrize("linear, angular", [(0.02, 0.2), (-0.02, -0.2)])
def test_rest_velocity_at_the_caps_is_accepted(rig, linear: float, angular: float) -> None:
    link, clock, arbiter, lease_id, config = rig
    arbiter.set_caps(0.02, 0.2)
    arbiter.set_velocity(lease_id, linear, angular, config.max_command_lifetime_s)
    out = run_ticks(arbiter, clock, 10)
    assert (out.linear_mps, out.angular_rps) == (pytest.approx(linear), pytest.approx(angular))


@pytest.mark.parametrize("field, name", [("linear", "linear_mps"), ("angular", "angular_rps"), ("lifetime", "lifetime_s")])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_rest_velocity_refuses_non_finite(rig, field: str, name: str, bad: float) -> None:
    link, clock, arbiter, lease_id, _ = rig
    args = {"linear": 0.01, "angular": 0.1, "lifetime": 0.2} | {field: bad}
    with pytest.raises(CommandRejected, match=f"^{name} must be a finite number within ±"):
        arbiter.set_velocity(lease_id, args["linear"], args["angular"], args["lifetime"])
    assert run_ticks(arbiter, clock, 2).is_zero


@pytest.mark.parametrize("lifetime_s", [0.0, -0.1])
def test_rest_velocity_refuses_non_positive_lifetime(rig, lifetime_s: float) -> None:
    link, clock, arbiter, lease_id, _ = rig
    with pytest.raises(CommandRejected, match="positive"):
        arbiter.set_velocity(lease_id, 0.01, 0.0, lifetime_s)
    assert run_ticks(arbiter, clock, 2).is_zero


@pytest.mark.parametrize("caps, name", [((-0.01, 0.2), "max_linear_mps"), ((0.02, -0.1), "max_angular_rps"),
                                         ((math.nan, 0.2), "max_linear_mps"), ((0.02, math.inf), "max_angular_rps"),
                                         ((0.02, 0.6), "max_angular_rps"), ((0.06, 0.2), "max_linear_mps")])
def test_caps_outside_zero_and_the_config_are_refused(rig, caps: tuple[float, float], name: str) -> None:
    link, clock, arbiter, lease_id, config = rig
    with pytest.raises(CommandRejected, match=rf"^{name} must be in \[0, "):
        arbiter.set_caps(*caps)
    assert arbiter.caps == (config.max_linear_mps, config.max_angular_rps)


def test_caps_may_be_zero_or_the_configured_ones(rig) -> None:
    link, clock, arbiter, lease_id, config = rig
    arbiter.set_caps(0.0, 0.0)
    assert drive_until_steady(arbiter, clock, lease_id, 1.0, 1.0).is_zero
    arbiter.set_caps(config.max_linear_mps, config.max_angular_rps)
    assert arbiter.state().max_linear_mps == config.max_linear_mps
    assert arbiter.state().max_angular_rps == config.max_angular_rps


def test_client_gone_zeroes_the_link_at_once(rig) -> None:
    """No tick in between: the zero reaches the link inside `client_gone` itself."""
    link, clock, arbiter, lease_id, _ = rig
    assert drive_until_steady(arbiter, clock, lease_id, 1.0, 1.0, ticks=5).linear_mps > 0
    sent_before = len(link.sent)
    arbiter.client_gone(lease_id)
    assert len(link.sent) == sent_before + 1 and link.sent[-1].is_zero
    assert arbiter.state().command.is_zero and arbiter.lease_holder is None
    assert run_ticks(arbiter, clock, 1).is_zero


@pytest.mark.parametrize("other", [None, "a-watcher-lease-id"])
def test_a_watcher_going_away_does_not_stop_the_driver(rig, other: str | None) -> None:
    link, clock, arbiter, lease_id, _ = rig
    drive_until_steady(arbiter, clock, lease_id, 1.0, 0.0, ticks=5)
    sent_before = len(link.sent)
    arbiter.client_gone(other)
    assert len(link.sent) == sent_before  # no zero was sent
    assert arbiter.lease_holder == "tester"
    arbiter.set_joystick(lease_id, 1.0, 0.0, deadman=True)
    assert run_ticks(arbiter, clock, 1).linear_mps > 0


def test_release_with_a_wrong_lease_id_is_refused_and_changes_nothing(rig) -> None:
    link, clock, arbiter, lease_id, _ = rig
    moving = drive_until_steady(arbiter, clock, lease_id, 1.0, 0.0, ticks=5)
    sent_before = len(link.sent)
    assert arbiter.release_lease("not-the-lease") is False
    assert len(link.sent) == sent_before and arbiter.state().command == moving
    assert arbiter.lease_holder == "tester" and arbiter.holds_lease(lease_id)
    with pytest.raises(LeaseError):
        arbiter.acquire_lease("watcher")
    clock.advance(arbiter.config.tick_s)
    assert arbiter.tick().linear_mps >= moving.linear_mps


def test_release_with_the_lease_id_zeroes_at_once_and_frees_the_lease(rig) -> None:
    link, clock, arbiter, lease_id, _ = rig
    drive_until_steady(arbiter, clock, lease_id, 1.0, 1.0, ticks=5)
    assert arbiter.release_lease(lease_id) is True
    assert link.sent[-1].is_zero and arbiter.state().command.is_zero
    assert not arbiter.holds_lease(lease_id) and arbiter.lease_holder is None
    assert arbiter.release_lease(lease_id) is False  # once only
    other = arbiter.acquire_lease("next")  # taken over before any tick: the old input is gone
    assert other.lease_id != lease_id
    assert run_ticks(arbiter, clock, 1).is_zero and arbiter.state().reason == "idle"


def test_holds_lease_is_true_only_for_the_live_lease(rig) -> None:
    link, clock, arbiter, lease_id, config = rig
    assert arbiter.holds_lease(lease_id)
    assert not arbiter.holds_lease(None) and not arbiter.holds_lease("other")
    clock.advance(config.lease_timeout_s / 2)
    assert arbiter.holds_lease(lease_id)  # asking does not refresh …
    clock.advance(config.lease_timeout_s / 2 + 0.01)
    assert not arbiter.holds_lease(lease_id)  # … so it lapses on time


def test_touch_keeps_the_lease_alive_without_driving(rig) -> None:
    link, clock, arbiter, lease_id, config = rig
    for _ in range(4):
        clock.advance(config.lease_timeout_s * 0.9)
        arbiter.touch_lease(lease_id)
    assert arbiter.lease_holder == "tester"
    assert run_ticks(arbiter, clock, 1).is_zero
    with pytest.raises(LeaseError):
        arbiter.touch_lease("other")


def test_a_refused_input_does_not_keep_the_lease_alive(rig) -> None:
    link, clock, arbiter, lease_id, config = rig
    arbiter.estop("test")
    for _ in range(4):
        clock.advance(config.lease_timeout_s * 0.4)
        with pytest.raises(EStopLatched):
            arbiter.set_joystick(lease_id, 1.0, 0.0, deadman=True)
    assert arbiter.lease_holder is None


def test_lease_lapse_drops_the_input_for_good(rig) -> None:
    link, clock, arbiter, lease_id, config = rig
    arbiter.set_velocity(lease_id, 0.02, 0.0, config.max_command_lifetime_s)
    assert run_ticks(arbiter, clock, 1).linear_mps > 0
    clock.advance(config.lease_timeout_s + 0.01)
    assert arbiter.tick().is_zero and arbiter.state().reason == "no-lease"
    assert arbiter._input is None  # a new holder does not inherit the old one's input


def test_stop_zeroes_at_once_and_forgets_the_input(rig) -> None:
    link, clock, arbiter, lease_id, _ = rig
    drive_until_steady(arbiter, clock, lease_id, -1.0, 1.0, ticks=5)
    sent_before = len(link.sent)
    arbiter.stop()
    assert len(link.sent) == sent_before + 1 and link.sent[-1].is_zero
    assert arbiter.state().command.is_zero
    assert run_ticks(arbiter, clock, 1).is_zero and arbiter.state().reason == "idle"  # not "fault"
    assert arbiter.lease_holder == "tester"  # stopping keeps the lease


def test_estop_zeroes_at_once_and_reports(rig) -> None:
    link, clock, arbiter, lease_id, _ = rig
    drive_until_steady(arbiter, clock, lease_id, 1.0, -1.0, ticks=5)
    sent_before = len(link.sent)
    arbiter.estop("bumper")
    assert len(link.sent) == sent_before + 1 and link.sent[-1].is_zero
    state = arbiter.state()
    assert state.estop and state.estop_reason == "bumper" and state.command.is_zero
    assert run_ticks(arbiter, clock, 1).is_zero and arbiter.state().reason == "estop"
    with pytest.raises(EStopLatched, match="bumper"):
        arbiter.set_velocity(lease_id, 0.01, 0.0, 0.2)
    arbiter.reset_estop(lease_id)
    state = arbiter.state()
    assert state.estop is False and state.estop_reason == ""
    assert run_ticks(arbiter, clock, 1).is_zero and arbiter.state().reason == "needs-release"  # not "fault"


def test_estop_without_a_reason_says_operator(rig) -> None:
    link, clock, arbiter, lease_id, _ = rig
    arbiter.estop()
    assert arbiter.state().estop_reason == "operator"


def test_estop_reset_does_not_resume_a_rest_command(rig) -> None:
    link, clock, arbiter, lease_id, config = rig
    arbiter.set_velocity(lease_id, 0.02, 0.0, config.max_command_lifetime_s)
    run_ticks(arbiter, clock, 1)
    arbiter.estop()
    arbiter.reset_estop(lease_id)  # straight away: the old command has not expired yet
    assert run_ticks(arbiter, clock, 1).is_zero


def test_refusals_name_the_reason_and_change_nothing(rig) -> None:
    link, clock, arbiter, lease_id, _ = rig
    link._set_status(LinkState.DISCONNECTED, "cable")
    with pytest.raises(LinkUnavailable, match="^robot link is disconnected: cable$"):
        arbiter.set_velocity(lease_id, 0.01, 0.0, 0.2)
    assert arbiter.state().link_detail == "cable"
    link._set_status(LinkState.CONNECTING)
    with pytest.raises(LinkUnavailable, match="^robot link is connecting: no detail$"):
        arbiter.set_joystick(lease_id, 1.0, 0.0, deadman=True)
    link._set_status(LinkState.CONNECTED)
    assert arbiter._input is None


def test_state_reports_what_was_sent(rig) -> None:
    link, clock, arbiter, lease_id, config = rig
    out = drive_until_steady(arbiter, clock, lease_id, 1.0, 1.0, ticks=4)
    state = arbiter.state()
    assert state.command == out and state.reason == "drive" and state.ticks == 4
    assert state.lease_holder == "tester" and state.link_state is LinkState.CONNECTED
    assert (state.max_linear_mps, state.max_angular_rps) == (config.max_linear_mps, config.max_angular_rps)
    assert state.send_failures == 0 and not state.estop


def test_sent_and_targets_topics_carry_each_command_and_input(rig) -> None:
    link, clock, arbiter, lease_id, _ = rig
    sent, taken = [], []
    arbiter.sent.subscribe(sent.append)
    arbiter.targets.subscribe(taken.append)
    arbiter.set_joystick(lease_id, 1.0, 0.0, deadman=True, seq=7, received_s=1.5)
    assert [t.seq for t in taken] == [7] and taken[0].received_s == 1.5
    run_ticks(arbiter, clock, 1)
    arbiter.stop()
    arbiter.estop("test")
    arbiter.reset_estop(lease_id)
    arbiter.release_lease(lease_id)
    assert [s.reason for s in sent] == ["drive", "stop", "estop", "released"]
    assert sent[0].source is taken[0] and sent[0].command == link.sent[0]
    assert isinstance(sent[0].sent_s, float) and sent[0].sent_s >= taken[0].taken_s  # perf_counter, after the take
    assert all(s.source is None and s.command.is_zero for s in sent[1:])


def test_a_fresh_arbiter_is_idle_and_clear(rig) -> None:
    link, clock, arbiter, lease_id, config = rig
    state = arbiter.state()
    assert state.reason == "idle" and state.estop is False and state.estop_reason == ""
    assert state.command.is_zero and state.ticks == 0
    assert arbiter.tick().is_zero and arbiter.state().reason == "idle"  # no input yet (not a fault)


def test_input_holds_up_to_and_including_its_expiry(rig) -> None:
    link, clock, arbiter, lease_id, _ = rig
    assert clock.now_s == 100.0
    arbiter.set_velocity(lease_id, 0.02, 0.0, lifetime_s=0.25)  # expires at 100.25, exactly representable
    clock.now_s = 100.25
    assert arbiter.tick().linear_mps > 0 and arbiter.state().reason == "drive"
    clock.now_s = 100.25 + 2**-40
    assert arbiter.tick().is_zero and arbiter.state().reason == "stale"


class FlakyLink(RecordingLink):
    """Its `connected` raises once when asked to: a fault inside the tick's computation."""

    def __init__(self) -> None:
        super().__init__()
        self.fail_next = False

    @property
    def connected(self) -> bool:
        if self.fail_next:
            self.fail_next = False
            raise RuntimeError("status read failed")
        return super().connected


def test_a_fault_inside_the_tick_sends_zero_and_drops_the_input() -> None:
    link = FlakyLink()
    link.start()
    clock = FakeClock()
    arbiter = TeleopArbiter(link, TeleopConfig(), clock=clock)
    lease_id = arbiter.acquire_lease("t").lease_id
    sent = []
    arbiter.sent.subscribe(sent.append)
    assert drive_until_steady(arbiter, clock, lease_id, 1.0, 1.0, ticks=5).linear_mps > 0
    link.fail_next = True
    clock.advance(arbiter.config.tick_s)
    assert arbiter.tick().is_zero
    assert link.sent[-1].is_zero and sent[-1].reason == "fault" and sent[-1].source is None
    state = arbiter.state()
    assert state.reason == "fault" and state.command.is_zero
    assert run_ticks(arbiter, clock, 1).is_zero and arbiter.state().reason == "idle"  # the input was dropped


def test_close_without_start_sends_zero_and_forgets_everything(rig) -> None:
    link, clock, arbiter, lease_id, _ = rig
    drive_until_steady(arbiter, clock, lease_id, 1.0, 1.0, ticks=5)
    arbiter.close()
    assert link.sent[-1].is_zero and arbiter.state().command.is_zero
    assert arbiter.tick().is_zero and arbiter.state().reason == "idle"


def test_send_failures_are_counted() -> None:
    link = ExplodingLink()
    link.start()
    clock = FakeClock()
    arbiter = TeleopArbiter(link, TeleopConfig(), clock=clock)
    lease_id = arbiter.acquire_lease("t").lease_id
    for _ in range(3):
        arbiter.set_joystick(lease_id, 1.0, 0.0, deadman=True)
        run_ticks(arbiter, clock, 1)
    assert arbiter.state().send_failures == 3


# ---------------------------------------------------------------------------------- the output thread
# Real time, so the bounds are loose: they separate "forwarded at once, at most max_output_hz" from
# "only at rate_hz" (or "as fast as inputs come") by factors of 2 or more, not by milliseconds.
class TimedLink(RecordingLink):
    def __init__(self) -> None:
        super().__init__()
        self.sent_at: list[float] = []  # time.monotonic() of each command

    def send_velocity(self, command: VelocityCommand) -> None:
        super().send_velocity(command)
        self.sent_at.append(time.monotonic())


def threaded(**config) -> tuple[TimedLink, TeleopArbiter]:
    link = TimedLink()
    link.start()
    return link, TeleopArbiter(link, TeleopConfig(rate_hz=20.0, max_output_hz=100.0, **config))


def test_thread_without_input_sends_at_rate_hz_only() -> None:
    link, arbiter = threaded()
    arbiter.start()
    time.sleep(1.0)
    arbiter.close()
    assert 8 <= len(link.sent) <= 23  # 20 Hz for 1 s (+ close's zero); never at max_output_hz
    assert all(c.is_zero for c in link.sent)


def test_thread_forwards_fresh_inputs_at_once_but_at_most_max_output_hz() -> None:
    link, arbiter = threaded()
    sent = []
    arbiter.sent.subscribe(sent.append)
    lease_id = arbiter.acquire_lease("t").lease_id
    arbiter.start()
    end_s = time.monotonic() + 1.0
    while time.monotonic() < end_s:  # a 1 kHz joystick
        arbiter.set_joystick(lease_id, 1.0, 0.0, deadman=True)
        time.sleep(0.001)
    arbiter.close()
    stamps = [s.sent_s for s in sent if s.reason == "drive"]
    gaps_ms = np.diff(stamps) * 1e3
    assert len(stamps) > 20  # more than the 20 ticks a second alone would send
    assert gaps_ms.min() >= 9.0  # 100 Hz ceiling (10 ms), however fast the inputs come
    assert np.median(gaps_ms) < 15.0  # forwarded as soon as the ceiling allows (ticks alone: 50 ms)


def test_thread_forwards_an_input_taken_before_it_started() -> None:
    link, arbiter = threaded()
    lease_id = arbiter.acquire_lease("t").lease_id
    arbiter.set_joystick(lease_id, 1.0, 0.0, deadman=True)
    arbiter.start()
    try:
        wait_for(lambda: any(c.linear_mps > 0 for c in link.sent), 2.0, "the input to be sent")
    finally:
        arbiter.close()


def test_thread_is_a_named_daemon() -> None:
    link, arbiter = threaded()
    arbiter.start()
    try:
        (thread,) = [t for t in threading.enumerate() if t.name == "teleop-arbiter"]
        assert thread.daemon  # a stuck link must not keep the process alive
    finally:
        arbiter.close()


# ------------------------------------------------------- the e-stop's record, its reset, the audit events
# (tests/test_estop_reset.py holds these end to end; here at the arbiter alone, in the mutation group's
# quick selection.)
def events_of(arbiter: TeleopArbiter) -> list:
    events: list = []
    arbiter.events.subscribe(events.append)
    return events


def test_lease_events_name_the_holder_and_carry_a_wall_clock_stamp(rig) -> None:
    link, clock, arbiter, lease_id, _ = rig
    events = events_of(arbiter)
    arbiter.release_lease(lease_id)
    before_s = time.time()
    arbiter.acquire_lease("second driver")
    after_s = time.time()
    assert [(e.kind, e.message, e.data) for e in events] == [
        ("lease_released", "drive lease released", {}),
        ("lease_acquired", "second driver holds the drive lease", {"holder": "second driver"})]
    assert before_s <= events[1].stamp_s <= after_s  # time.time(), not the arbiter's monotonic clock


def test_estop_event_and_latch_carry_who_pressed_it_and_why(rig) -> None:
    link, clock, arbiter, lease_id, _ = rig
    events = events_of(arbiter)
    before_s = time.time()
    arbiter.estop("both grips", "teleop 127.0.0.1:5001 xr", by_driver=True)
    arbiter.estop()  # the defaults: an operator's press at the server itself, driver unknown
    after_s = time.time()
    assert [(e.kind, e.message, e.data) for e in events] == [
        ("estop", "e-stop latched: both grips",
         {"reason": "both grips", "sender": "teleop 127.0.0.1:5001 xr", "by_driver": True}),
        ("estop", "e-stop latched: operator", {"reason": "operator", "sender": "local", "by_driver": None})]
    assert all(before_s <= e.stamp_s <= after_s for e in events)
    first, second = arbiter.state().estop_latches
    assert (first.reason, first.sender) == ("both grips", "teleop 127.0.0.1:5001 xr")
    assert (second.reason, second.sender) == ("operator", "local")
    assert before_s <= first.stamp_s <= second.stamp_s <= after_s


def test_reset_event_names_its_sender(rig) -> None:
    link, clock, arbiter, lease_id, _ = rig
    arbiter.estop("test")
    events = events_of(arbiter)
    assert arbiter.reset_estop(lease_id, "rest 127.0.0.1:5003") is True
    arbiter.estop("test")
    assert arbiter.reset_estop(lease_id) is True  # the default sender: the server itself
    assert arbiter.reset_estop(lease_id) is False  # not latched: no event
    resets = [(e.kind, e.message, e.data) for e in events if e.kind != "estop"]
    assert resets == [("estop_reset", "e-stop reset by rest 127.0.0.1:5003", {"sender": "rest 127.0.0.1:5003"}),
                      ("estop_reset", "e-stop reset by local", {"sender": "local"})]


def test_presses_are_counted_each_once_and_stored_up_to_the_cap(rig) -> None:
    from rf.robot.arbiter import MAX_ESTOP_LATCHES

    link, clock, arbiter, lease_id, _ = rig
    state = arbiter.state()
    assert state.estop_presses == 0 and state.estop_latches == () and state.needs_release is False
    for n in range(1, MAX_ESTOP_LATCHES + 3):
        arbiter.estop(f"press {n}")
        assert arbiter.state().estop_presses == n
    state = arbiter.state()
    assert [p.reason for p in state.estop_latches] == [f"press {n}" for n in range(1, MAX_ESTOP_LATCHES + 1)]
    assert state.estop_reason == "press 1"
    arbiter.reset_estop(lease_id)
    state = arbiter.state()
    assert state.estop_presses == 0 and state.estop_latches == () and state.needs_release is True


def test_reset_while_a_lease_is_held_is_its_holders_only(rig) -> None:
    link, clock, arbiter, lease_id, _ = rig
    arbiter.estop("test")
    for presented in (None, "guessed-id"):
        with pytest.raises(LeaseError, match="held by 'tester', not by this client"):
            arbiter.reset_estop(presented, "intruder")
        assert arbiter.state().estop and not arbiter.state().needs_release
    arbiter.release_lease(lease_id)
    assert arbiter.reset_estop(None, "anyone") is True  # no lease held: any caller may
    assert arbiter.reset_estop(None, "anyone") is False


NOT_REARMED = r"^the e-stop was reset: let go of the deadman \(or centre the stick\), then press it again to drive$"


@pytest.mark.parametrize("linear, angular", [(1.0, 0.0), (0.0, 1.0), (-0.5, 0.0), (0.0, -0.5), (1.0, 1.0)])
def test_after_a_reset_a_held_deadman_with_the_stick_off_centre_is_refused(rig, linear, angular) -> None:
    from rf.robot import NotRearmed

    link, clock, arbiter, lease_id, _ = rig
    arbiter.estop("test")
    arbiter.reset_estop(lease_id)
    with pytest.raises(NotRearmed, match=NOT_REARMED):
        arbiter.set_joystick(lease_id, linear, angular, deadman=True)
    assert arbiter.state().needs_release is True and run_ticks(arbiter, clock, 1).is_zero


@pytest.mark.parametrize("linear, angular, deadman", [(1.0, -1.0, False), (0.0, 0.0, True), (0.05, 0.0, True)])
def test_after_a_reset_a_released_input_rearms(rig, linear, angular, deadman) -> None:
    """Deadman up (stick anywhere) or the stick centred (inside the dead zone) with it held: let go."""
    link, clock, arbiter, lease_id, _ = rig
    arbiter.estop("test")
    arbiter.reset_estop(lease_id)
    arbiter.set_joystick(lease_id, linear, angular, deadman=deadman)
    assert arbiter.state().needs_release is False
    assert run_ticks(arbiter, clock, 1).is_zero  # letting go itself moves nothing
    arbiter.set_joystick(lease_id, 1.0, 0.0, deadman=True)  # pressed again: drives
    assert run_ticks(arbiter, clock, 1).linear_mps > 0


def test_a_rest_twist_after_a_reset_rearms_the_joystick_too(rig) -> None:
    link, clock, arbiter, lease_id, _ = rig
    arbiter.estop("test")
    arbiter.reset_estop(lease_id)
    arbiter.set_velocity(lease_id, 0.02, 0.0, 0.2)  # the fresh, deliberate command
    assert arbiter.state().needs_release is False
    arbiter.set_joystick(lease_id, 1.0, 0.0, deadman=True)
    assert run_ticks(arbiter, clock, 1).linear_mps > 0


class ReplayLink(RecordingLink):
    @property
    def drive_refusal(self) -> str | None:
        return "a replayed recording takes no drive input"


def test_a_link_that_refuses_driving_says_why() -> None:
    link, clock = ReplayLink(), FakeClock()
    link.start()
    arbiter = TeleopArbiter(link, TeleopConfig(), clock=clock)
    lease_id = arbiter.acquire_lease("t").lease_id
    with pytest.raises(LinkUnavailable, match="^a replayed recording takes no drive input$"):
        arbiter.set_joystick(lease_id, 1.0, 0.0, deadman=True)
    assert run_ticks(arbiter, clock, 1).is_zero


def test_a_failing_listener_neither_stops_the_robot_nor_hides_which_stream_it_was_on(rig, caplog) -> None:
    link, clock, arbiter, lease_id, _ = rig

    def broken(value) -> None:
        raise RuntimeError("listener bug")

    for topic in (arbiter.sent, arbiter.targets, arbiter.events):
        topic.subscribe(broken)
    arbiter.set_joystick(lease_id, 1.0, 0.0, deadman=True)
    assert run_ticks(arbiter, clock, 1).linear_mps > 0
    arbiter.estop("test")
    assert link.sent[-1].is_zero and arbiter.state().estop
    logged = {r.getMessage() for r in caplog.records if r.levelname == "ERROR"}
    assert logged == {"listener of teleop.sent failed", "listener of teleop.targets failed",
                      "listener of teleop.events failed"}
