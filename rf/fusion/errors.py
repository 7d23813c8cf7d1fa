"""The error types of the live depth → world points pipeline."""

from __future__ import annotations


class FusionInputError(ValueError):
    """A frame (or a camera/stereo parameter) is malformed: wrong shape, dtype, scale or size.

    Raised before anything is changed, with a message naming the offending field.
    """


class PoseUnavailable(LookupError):
    """The pose buffer cannot give the robot's pose at the asked time.

    `reason` is one of:
      "empty"   — no odometry sample yet;
      "too_old" — the time is before the oldest sample kept;
      "not_yet" — the time is after the newest sample (waiting may help);
      "gap"     — the two samples around the time are too far apart to interpolate honestly.
    """

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


class FrameDropped(RuntimeError):
    """A frame was not fused; `reason` names why (e.g. "pose_not_yet", "pose_too_old")."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason
