"""`TeleopArbiter`: the one place velocity commands reach the robot link.

Inputs (websocket joystick, REST, GUI) only set a *target*; a thread of the arbiter's own hands
commands to the link. It sends at `rate_hz` however sparse the input (the robot side never goes
silent, and a stale input turns into zeros on the next tick), and it forwards each fresh input at
once instead of waiting for the next tick, at most `max_output_hz` however fast the input comes —
the autorepeat scheme of ROS's joy node, so a joystick's latency is not the tick quantisation.
Each tick computes:

    target = zero  if e-stop latched | link not connected | no lease | input stale | deadman up
                   | e-stop reset and the driver has not let go since
             else  the latest input (joystick axes → dead zone → × caps, or an absolute REST twist)
    output = ramp(previous output → target)   # speeding up ≤ one ramp step per tick period
                                              # (scaled by the time since the last output);
                                              # slowing down (and stopping) is immediate

and hands `output` to `link.send_velocity`. Anything going wrong in a tick sends zero.
Time is an injectable monotonic clock so tests can drive `tick()` by hand.

Resetting the e-stop never starts motion by itself (ISO 13850, IEC 60204-1): while a lease is held
only its holder may reset, the reset forgets every input, and afterwards joystick input is refused
(`NotRearmed`) until the driver sends a released one (deadman up or the stick centred); a REST
twist sent after the reset is itself the fresh, deliberate command. Each press of the e-stop is
kept with its sender (`EStopLatch`): the first one's reason is the e-stop's reason, later presses
add themselves to the list instead of overwriting it.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from typing import Callable

from rf.links.base import LinkDown, LinkEvent, LinkState, LinkStatus, RobotLink, Topic, VelocityCommand
from rf.robot.config import TeleopConfig
from rf.robot.lease import Lease, LeaseError, LeaseManager

log = logging.getLogger(__name__)


class EStopLatched(RuntimeError):
    """Driving was refused because the e-stop is latched (reset it first)."""


class NotRearmed(RuntimeError):
    """Joystick input after an e-stop reset, before the driver let go: refused (let go, press again)."""


class CommandRejected(ValueError):
    """A drive input outside what the arbiter accepts (non-finite, beyond the caps); nothing changed."""


class LinkUnavailable(RuntimeError):
    """Driving was refused because the robot link is not connected."""


@dataclasses.dataclass(frozen=True)
class DriveInput:
    """The latest drive request. Either joystick axes (scaled by the caps) or an absolute twist."""

    linear_mps: float
    angular_rps: float
    deadman: bool
    expires_s: float  # arbiter clock: past this the input is stale → zero
    seq: int | None = None
    received_s: float | None = None  # perf_counter when the transport received it (benchmarks)
    taken_s: float | None = None  # perf_counter when the arbiter made it the target


@dataclasses.dataclass(frozen=True)
class SentCommand:
    """One command handed to the link, with the input it came from (None when zeroed)."""

    command: VelocityCommand
    sent_s: float  # perf_counter after `send_velocity` returned
    reason: str  # "drive", or why it is zero: "estop", "stale", "deadman", "no-lease", "link", ...
    source: DriveInput | None


@dataclasses.dataclass(frozen=True)
class EStopLatch:
    """One press of the e-stop while latched (the first one latched it)."""

    reason: str
    sender: str  # who pressed it, as the transport knows it (e.g. "rest 127.0.0.1:51200")
    stamp_s: float  # wall clock (time.time())


MAX_ESTOP_LATCHES = 16  # presses kept per latch; more are counted, not stored (a flood must not grow memory)


@dataclasses.dataclass(frozen=True)
class ArbiterState:
    command: VelocityCommand  # last output
    reason: str
    estop: bool
    estop_reason: str  # the first press's reason ("" when clear)
    estop_latches: tuple[EStopLatch, ...]  # every press since the latch, first first (at most MAX_ESTOP_LATCHES)
    estop_presses: int  # presses since the latch, stored or not
    needs_release: bool  # e-stop reset: joystick driving waits for a released deadman / centred stick
    lease_holder: str | None
    link_state: LinkState
    link_detail: str
    max_linear_mps: float
    max_angular_rps: float
    ticks: int
    send_failures: int


def apply_dead_zone(axis: float, dead_zone: float) -> float:
    """Axis in [-1, 1] → 0 inside the dead zone, rescaled so the edge of the zone is 0 and ±1 stays ±1."""
    magnitude = abs(axis)
    if magnitude <= dead_zone:
        return 0.0
    return math.copysign((magnitude - dead_zone) / (1.0 - dead_zone), axis)


def ramp(current: float, target: float, step: float) -> float:
    """One tick towards `target`: speeding up by at most `step`, slowing or reversing through 0 at once."""
    base = current if current * target > 0.0 else 0.0
    if abs(target) <= abs(base):
        return target
    return base + math.copysign(min(step, abs(target) - abs(base)), target)


class TeleopArbiter:
    def __init__(
        self,
        link: RobotLink,
        config: TeleopConfig,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.link = link
        self.config = config
        self._clock = clock
        self._lock = threading.RLock()
        # Held across compute-and-send of a tick and around every immediate zero, so a tick that
        # computed "drive" just before a stop cannot reach the link after the stop's zero.
        self._send_lock = threading.Lock()
        self._leases = LeaseManager(config.lease_timeout_s)
        self._input: DriveInput | None = None
        self._output = VelocityCommand.zero()
        self._last_tick_s: float | None = None  # arbiter clock of the last output (ramp scaling)
        self._reason = "idle"
        self._estop = False
        self._estop_latches: list[EStopLatch] = []
        self._estop_presses = 0
        self._needs_release = False  # set by a reset, cleared by the driver's released input
        self._caps = (config.max_linear_mps, config.max_angular_rps)
        self._ticks = 0
        self._send_failures = 0
        self.sent: Topic[SentCommand] = Topic("teleop.sent")
        self.targets: Topic[DriveInput] = Topic("teleop.targets")  # every input taken (listeners: quick)
        self.events: Topic[LinkEvent] = Topic("teleop.events")  # lease and e-stop changes (listeners: quick)
        self._unsubscribe = link.status_changed.subscribe(self._on_link_status)
        self._stop = threading.Event()
        self._fresh_input = threading.Event()  # set by every input taken: forward it now
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        """Start the fixed-rate output thread."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="teleop-arbiter", daemon=True)
            self._thread.start()

    def close(self) -> None:
        """Stop the thread, then hand one last zero to the link."""
        self._stop.set()
        self._fresh_input.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._unsubscribe()
        with self._lock:
            self._input = None
            self._output = VelocityCommand.zero()
        try:
            self.link.send_velocity(VelocityCommand.zero())
        except Exception:  # the link may be down or closed already; nothing left to stop
            pass

    def _run(self) -> None:
        period_s = self.config.tick_s
        min_gap_s = 1.0 / self.config.max_output_hz
        last_sent_s = -math.inf
        next_s = time.monotonic()
        while not self._stop.is_set():
            fresh = self._fresh_input.is_set()
            due_s = min(next_s, last_sent_s + min_gap_s) if fresh else next_s
            now_s = time.monotonic()
            if now_s >= due_s:
                self._fresh_input.clear()
                self.tick()
                # Every output restarts the period, so the steady stream never bursts after a stall
                # and never comes sooner than one period after a forwarded input.
                last_sent_s = time.monotonic()
                next_s = last_sent_s + period_s
            elif fresh:  # an input is waiting: sleep out the minimum gap only
                self._stop.wait(due_s - now_s)
            else:
                self._fresh_input.wait(due_s - now_s)

    # ------------------------------------------------------------------ lease
    def acquire_lease(self, holder: str) -> Lease:
        with self._lock:
            lease = dataclasses.replace(self._leases.acquire(holder, self._clock()))
        self._event("lease_acquired", f"{holder} holds the drive lease", holder=holder)
        return lease

    def _event(self, kind: str, message: str, **data: object) -> None:
        self.events.publish(LinkEvent(time.time(), kind, message, dict(data)))

    def release_lease(self, lease_id: str) -> bool:
        """Release and stop; True when `lease_id` held the lease."""
        with self._lock:
            released = self._leases.release(lease_id, self._clock())
            if released:
                self._input = None
                self._output = VelocityCommand.zero()
        if released:  # zero now, not at the next tick
            self._send_zero("released")
            self._event("lease_released", "drive lease released")
        return released

    def touch_lease(self, lease_id: str) -> None:
        """Keep the lease alive without driving (a holder that only watches for a moment)."""
        with self._lock:
            self._leases.check(lease_id, self._clock())

    def client_gone(self, lease_id: str | None) -> None:
        """A client's connection dropped: if it held the lease, stop and release."""
        if lease_id is not None:
            self.release_lease(lease_id)

    def holds_lease(self, lease_id: str | None) -> bool:
        """True while `lease_id` is the live lease (does not refresh it)."""
        with self._lock:
            lease = self._leases.current(self._clock())
            return lease is not None and lease_id is not None and lease.lease_id == lease_id

    @property
    def lease_holder(self) -> str | None:
        with self._lock:
            lease = self._leases.current(self._clock())
            return lease.holder if lease else None

    # ------------------------------------------------------------------ inputs
    def _check_can_drive(self, lease_id: str | None) -> None:
        """Raises the reason a drive input is refused; call under the lock.

        The lease is checked (and so refreshed) last: a refused input must not keep a lease alive.
        """
        if self._estop:
            raise EStopLatched(f"e-stop is latched ({self._estop_reason}); reset it before driving")
        status = self.link.status
        if status.state is not LinkState.CONNECTED:
            raise LinkUnavailable(f"robot link is {status.state.value}: {status.detail or 'no detail'}")
        if self.link.drive_refusal is not None:
            raise LinkUnavailable(self.link.drive_refusal)
        self._leases.check(lease_id, self._clock())

    def _set_input(self, drive: DriveInput) -> None:
        self._input = dataclasses.replace(drive, taken_s=time.perf_counter())
        self.targets.publish(self._input)
        self._fresh_input.set()

    def set_joystick(
        self,
        lease_id: str | None,
        linear_axis: float,
        angular_axis: float,
        deadman: bool,
        seq: int | None = None,
        received_s: float | None = None,
    ) -> None:
        """Axes in [-1, 1] (+linear forward, +angular counter-clockwise); valid for one watchdog period."""
        for name, value in (("linear_axis", linear_axis), ("angular_axis", angular_axis)):
            if not math.isfinite(value) or abs(value) > 1.0:
                raise CommandRejected(f"{name} must be a finite number in [-1, 1], not {value!r}")
        dz = self.config.dead_zone
        linear, angular = apply_dead_zone(linear_axis, dz), apply_dead_zone(angular_axis, dz)
        with self._lock:
            self._check_can_drive(lease_id)
            if self._needs_release:
                if deadman and (linear != 0.0 or angular != 0.0):
                    raise NotRearmed("the e-stop was reset: let go of the deadman (or centre the stick), "
                                     "then press it again to drive")
                self._needs_release = False  # the driver let go: the next press drives
            max_linear_mps, max_angular_rps = self._caps
            self._set_input(
                DriveInput(
                    linear_mps=linear * max_linear_mps,
                    angular_rps=angular * max_angular_rps,
                    deadman=deadman,
                    expires_s=self._clock() + self.config.watchdog_s,
                    seq=seq,
                    received_s=received_s,
                )
            )

    def set_velocity(
        self, lease_id: str | None, linear_mps: float, angular_rps: float, lifetime_s: float
    ) -> None:
        """An absolute twist held for `lifetime_s`; beyond the caps it is refused, never clamped."""
        max_linear_mps, max_angular_rps = self.caps
        checks = (
            ("linear_mps", linear_mps, max_linear_mps),
            ("angular_rps", angular_rps, max_angular_rps),
            ("lifetime_s", lifetime_s, self.config.max_command_lifetime_s),
        )
        for name, value, limit in checks:
            if not math.isfinite(value) or abs(value) > limit:
                raise CommandRejected(f"{name} must be a finite number within ±{limit}, not {value!r}")
        if lifetime_s <= 0.0:
            raise CommandRejected(f"lifetime_s must be positive, not {lifetime_s!r}")
        with self._lock:
            self._check_can_drive(lease_id)
            self._needs_release = False  # a twist sent after the reset is a fresh, deliberate command
            self._set_input(
                DriveInput(linear_mps, angular_rps, True, self._clock() + lifetime_s)
            )

    def stop(self) -> None:
        """Zero now (anyone may ask; stopping is always safe)."""
        with self._lock:
            self._input = None
            self._output = VelocityCommand.zero()
        self._send_zero("stop")

    def estop(self, reason: str = "operator", sender: str = "local", by_driver: bool | None = None) -> None:
        """Latch the e-stop: zero until `reset_estop`. Anyone may press it; each press is kept with
        its `sender`, and the first one's reason stays the e-stop's reason. `by_driver`: whether the
        lease holder pressed it (None: unknown), carried in the event so a study counts only the driver's."""
        latch = EStopLatch(reason, sender, time.time())
        with self._lock:
            self._estop = True
            self._estop_presses += 1
            if len(self._estop_latches) < MAX_ESTOP_LATCHES:
                self._estop_latches.append(latch)
            self._input = None
            self._output = VelocityCommand.zero()
        log.warning("e-stop latched: %s (by %s)", reason, sender)
        self._send_zero("estop")
        self._event("estop", f"e-stop latched: {reason}", reason=reason, sender=sender, by_driver=by_driver)

    def reset_estop(self, lease_id: str | None = None, sender: str = "local") -> bool:
        """Unlatch; True when it was latched. While a lease is held only `lease_id` of its holder may
        (`LeaseError` otherwise, nothing changed). Nothing moves afterwards until the driver lets go:
        joystick input is refused until a released one arrives, a REST twist must be sent anew."""
        with self._lock:
            if self._leases.current(self._clock()) is not None:
                self._leases.check(lease_id, self._clock())
            if not self._estop:
                return False
            self._estop = False
            self._estop_latches, self._estop_presses = [], 0
            self._needs_release = True
            self._input = None
            self._output = VelocityCommand.zero()
        log.info("e-stop reset by %s", sender)
        self._event("estop_reset", f"e-stop reset by {sender}", sender=sender)
        return True

    @property
    def _estop_reason(self) -> str:
        return self._estop_latches[0].reason if self._estop_latches else ""

    @property
    def caps(self) -> tuple[float, float]:
        """(max_linear_mps, max_angular_rps) in force now."""
        with self._lock:
            return self._caps

    def set_caps(self, max_linear_mps: float, max_angular_rps: float) -> None:
        """Lower (or restore) the caps at run time; never above the configured ones."""
        checks = (
            ("max_linear_mps", max_linear_mps, self.config.max_linear_mps),
            ("max_angular_rps", max_angular_rps, self.config.max_angular_rps),
        )
        for name, value, limit in checks:
            if not math.isfinite(value) or not 0.0 <= value <= limit:
                raise CommandRejected(f"{name} must be in [0, {limit}] (the configured cap), not {value!r}")
        with self._lock:
            self._caps = (max_linear_mps, max_angular_rps)

    # ------------------------------------------------------------------ output
    def _target(self, now_s: float) -> tuple[VelocityCommand, str, DriveInput | None]:
        if self._estop:
            return VelocityCommand.zero(), "estop", None
        if not self.link.connected:
            return VelocityCommand.zero(), "link", None
        if self._leases.current(now_s) is None:
            self._input = None
            return VelocityCommand.zero(), "no-lease", None
        drive = self._input
        if drive is None:
            return VelocityCommand.zero(), "needs-release" if self._needs_release else "idle", None
        if now_s > drive.expires_s:
            return VelocityCommand.zero(), "stale", None
        if not drive.deadman:
            return VelocityCommand.zero(), "deadman", None
        max_linear_mps, max_angular_rps = self._caps  # caps lowered since the input still apply
        return (
            VelocityCommand(
                max(-max_linear_mps, min(max_linear_mps, drive.linear_mps)),
                max(-max_angular_rps, min(max_angular_rps, drive.angular_rps)),
            ),
            "drive",
            drive,
        )

    def _send_zero(self, reason: str) -> None:
        with self._send_lock:
            self._send(VelocityCommand.zero(), reason, None)

    def tick(self) -> VelocityCommand:
        """Compute and send one output; returns what was sent."""
        with self._send_lock:
            return self._tick()

    def _tick(self) -> VelocityCommand:
        try:
            with self._lock:
                now_s = self._clock()
                target, reason, source = self._target(now_s)
                # A forwarded input comes sooner than a tick: it earns that fraction of a ramp step,
                # so the acceleration is the same whatever the input rate.
                period_s = self.config.tick_s
                elapsed_s = period_s if self._last_tick_s is None else now_s - self._last_tick_s
                step = min(max(elapsed_s, 0.0), period_s) / period_s
                output = VelocityCommand(
                    ramp(self._output.linear_mps, target.linear_mps, step * self.config.ramp_linear_mps_per_tick),
                    ramp(self._output.angular_rps, target.angular_rps, step * self.config.ramp_angular_rps_per_tick),
                )
                self._last_tick_s = now_s
                self._output = output
                self._reason = reason
                self._ticks += 1
        except Exception:  # a bug in the arbiter must stop the robot, not leave it moving
            log.exception("teleop tick failed; sending zero")
            with self._lock:
                self._output, self._reason, self._input = VelocityCommand.zero(), "fault", None
            output, reason, source = VelocityCommand.zero(), "fault", None
        self._send(output, reason, source)
        return output

    def _send(self, command: VelocityCommand, reason: str, source: DriveInput | None) -> None:
        try:
            self.link.send_velocity(command)
        except LinkDown:
            with self._lock:
                self._output, self._input = VelocityCommand.zero(), None
            return
        except Exception:
            log.exception("link.send_velocity failed; trying zero")
            with self._lock:
                self._send_failures += 1
                self._output, self._input = VelocityCommand.zero(), None
            try:
                self.link.send_velocity(VelocityCommand.zero())
            except Exception:
                pass
            return
        self.sent.publish(SentCommand(command, time.perf_counter(), reason, source))

    def _on_link_status(self, status: LinkStatus) -> None:
        # Any change of the link (drop, reconnect) forgets the input: a reconnected robot must not
        # resume the motion it had before the drop without a fresh, deliberate input.
        with self._lock:
            self._input = None
            self._output = VelocityCommand.zero()

    def state(self) -> ArbiterState:
        status = self.link.status
        with self._lock:
            lease = self._leases.current(self._clock())
            return ArbiterState(
                command=self._output,
                reason=self._reason,
                estop=self._estop,
                estop_reason=self._estop_reason,
                estop_latches=tuple(self._estop_latches),
                estop_presses=self._estop_presses,
                needs_release=self._needs_release,
                lease_holder=lease.holder if lease else None,
                link_state=status.state,
                link_detail=status.detail,
                max_linear_mps=self._caps[0],
                max_angular_rps=self._caps[1],
                ticks=self._ticks,
                send_failures=self._send_failures,
            )


__all__ = [
    "ArbiterState",
    "CommandRejected",
    "DriveInput",
    "EStopLatch",
    "EStopLatched",
    "LeaseError",
    "LinkUnavailable",
    "NotRearmed",
    "SentCommand",
    "TeleopArbiter",
    "apply_dead_zone",
    "ramp",
]
