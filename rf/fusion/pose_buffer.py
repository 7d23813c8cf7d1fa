"""A bounded, thread-safe history of odometry, queried at a frame's capture time.

The paper placed each depth frame with the *latest* odometry and names the resulting misalignment
as its main flaw. Here a frame is placed with the base pose interpolated at its capture stamp —
linear in position, slerp in rotation — between the two odometry samples around it; a frame whose
stamp the buffer does not (yet) cover gets no pose at all rather than a guessed one (tf2's
`MessageFilter` semantics: wait a little for the transform, then drop).
"""

from __future__ import annotations

import bisect
import math
import threading

import viser.transforms as vtf

from rf.fusion.config import FusionConfig
from rf.fusion.errors import FusionInputError, PoseUnavailable
from rf.links.base import Odometry

# Stamps closer than this are the same instant (float seconds since 1970 carry ~0.2 µs resolution).
_SAME_STAMP_S = 1e-6


def interpolate_se3(T0: vtf.SE3, T1: vtf.SE3, alpha: float) -> vtf.SE3:
    """Pose a fraction `alpha` ∈ [0, 1] of the way from T0 to T1 (lerp position, slerp rotation).

    Slerp as `R0 · exp(alpha · log(R0⁻¹ R1))`: constant angular velocity, and `SO3.log` takes the
    shorter arc (q and −q are the same rotation).
    """
    p = (1.0 - alpha) * T0.translation() + alpha * T1.translation()
    R0, R1 = T0.rotation().normalize(), T1.rotation().normalize()
    R = R0 @ vtf.SO3.exp(alpha * (R0.inverse() @ R1).log())
    return vtf.SE3.from_rotation_and_translation(R, p)


class PoseBuffer:
    """Odometry samples of the last `history_s` seconds, sorted by stamp.

    Samples may arrive out of order (a late one is inserted in place; a sample older than the kept
    history is ignored; one with the stamp of a kept sample replaces it). Safe to call from any
    thread: the link's I/O thread adds, the fusion worker queries and waits.
    """

    def __init__(self, history_s: float = 10.0, max_gap_s: float = 1.0, max_samples: int = 100_000) -> None:
        if not (math.isfinite(history_s) and history_s > 0):
            raise FusionInputError(f"history_s must be a positive number of seconds, not {history_s!r}")
        if not (math.isfinite(max_gap_s) and max_gap_s > 0):
            raise FusionInputError(f"max_gap_s must be a positive number of seconds, not {max_gap_s!r}")
        if max_samples < 2:
            raise FusionInputError(f"max_samples must be at least 2, not {max_samples!r}")
        self.history_s = float(history_s)
        self.max_gap_s = float(max_gap_s)
        self.max_samples = int(max_samples)
        self._stamps: list[float] = []  # ascending
        self._samples: list[Odometry] = []
        self._cond = threading.Condition()

    @staticmethod
    def from_config(config: FusionConfig) -> "PoseBuffer":
        """The buffer a `FusionConfig` asks for (history `pose_buffer_s`, gap `pose_max_gap_s`)."""
        return PoseBuffer(history_s=config.pose_buffer_s, max_gap_s=config.pose_max_gap_s)

    def __len__(self) -> int:
        with self._cond:
            return len(self._stamps)

    def add(self, odom: Odometry) -> None:
        """Insert one sample (a `Topic[Odometry]` listener); wakes threads waiting for coverage."""
        t = float(odom.stamp_s)
        if not math.isfinite(t):
            raise FusionInputError(f"odometry stamp_s must be finite, not {odom.stamp_s!r}")
        if not isinstance(odom.T_odom_base, vtf.SE3):
            raise FusionInputError(f"odometry T_odom_base must be a viser SE3, not {type(odom.T_odom_base).__name__}")
        with self._cond:
            if self._stamps and t < self._stamps[-1] - self.history_s:
                return  # older than everything we keep: it could never be asked for
            i = bisect.bisect_left(self._stamps, t - _SAME_STAMP_S)
            if i < len(self._stamps) and abs(self._stamps[i] - t) <= _SAME_STAMP_S:
                self._samples[i] = odom
            else:
                self._stamps.insert(i, t)
                self._samples.insert(i, odom)
            # Trim the history (keep at least two samples so the newest interval stays usable).
            cutoff = self._stamps[-1] - self.history_s
            drop = bisect.bisect_left(self._stamps, cutoff)
            drop = max(drop, len(self._stamps) - self.max_samples)
            drop = min(drop, len(self._stamps) - 2)
            if drop > 0:
                del self._stamps[:drop]
                del self._samples[:drop]
            self._cond.notify_all()

    def latest(self) -> Odometry | None:
        """The newest sample, or None while empty."""
        with self._cond:
            return self._samples[-1] if self._samples else None

    def span_s(self) -> tuple[float, float] | None:
        """(oldest, newest) stamp kept, or None while empty."""
        with self._cond:
            return (self._stamps[0], self._stamps[-1]) if self._stamps else None

    def pose_at(self, t_s: float) -> vtf.SE3:
        """`T_odom_base` at `t_s`, interpolated between the samples around it; raises `PoseUnavailable`."""
        t = float(t_s)
        if not math.isfinite(t):
            raise FusionInputError(f"query time must be finite, not {t_s!r}")
        with self._cond:
            stamps, samples = self._stamps, self._samples
            if not stamps:
                raise PoseUnavailable("empty", "no odometry received yet")
            if t < stamps[0] - _SAME_STAMP_S:
                raise PoseUnavailable(
                    "too_old", f"t={t:.6f} is {stamps[0] - t:.3f} s before the oldest odometry kept"
                )
            if t > stamps[-1] + _SAME_STAMP_S:
                raise PoseUnavailable("not_yet", f"t={t:.6f} is {t - stamps[-1]:.3f} s after the newest odometry")
            i = bisect.bisect_left(stamps, t)  # stamps[i-1] < t <= stamps[i]
            if i < len(stamps) and abs(stamps[i] - t) <= _SAME_STAMP_S:
                return samples[i].T_odom_base
            if i == 0:  # within _SAME_STAMP_S before the oldest
                return samples[0].T_odom_base
            if i == len(stamps):  # within _SAME_STAMP_S after the newest
                return samples[-1].T_odom_base
            t0, t1 = stamps[i - 1], stamps[i]
            s0, s1 = samples[i - 1], samples[i]
        if t1 - t0 > self.max_gap_s:
            raise PoseUnavailable(
                "gap", f"odometry has a {t1 - t0:.3f} s gap around t={t:.6f} (more than {self.max_gap_s} s)"
            )
        return interpolate_se3(s0.T_odom_base, s1.T_odom_base, (t - t0) / (t1 - t0))

    def wait_until_covered(self, t_s: float, timeout_s: float) -> bool:
        """Block until the newest sample is at or after `t_s` (then `pose_at` will not say "not_yet").

        Returns False when `timeout_s` passes first. True does not promise a pose: `t_s` may be
        older than the history ("too_old") or fall in a gap.
        """
        t = float(t_s)
        with self._cond:
            return self._cond.wait_for(
                lambda: bool(self._stamps) and self._stamps[-1] >= t - _SAME_STAMP_S, timeout=max(0.0, timeout_s)
            )
