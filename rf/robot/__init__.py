"""Safe teleoperation: the arbiter between operator inputs and the robot link."""

from rf.robot.arbiter import (
    CommandRejected,
    EStopLatched,
    LinkUnavailable,
    NotRearmed,
    TeleopArbiter,
)
from rf.robot.config import TeleopConfig
from rf.robot.lease import LeaseError

__all__ = ["CommandRejected", "EStopLatched", "LeaseError", "LinkUnavailable", "NotRearmed", "TeleopArbiter", "TeleopConfig"]
