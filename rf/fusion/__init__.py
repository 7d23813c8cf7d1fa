"""Live depth → world points: each RGB-D frame becomes coloured world points, placed with the
robot's pose at the frame's capture time and thinned to what a browser can draw at camera rate."""

from rf.fusion.config import FusionConfig
from rf.fusion.errors import FrameDropped, FusionInputError, PoseUnavailable
from rf.fusion.live_cloud import LiveCloud
from rf.fusion.pipeline import FusionPipeline, FusionStats
from rf.fusion.pose_buffer import PoseBuffer

__all__ = [
    "FrameDropped",
    "FusionConfig",
    "FusionInputError",
    "FusionPipeline",
    "FusionStats",
    "LiveCloud",
    "PoseBuffer",
    "PoseUnavailable",
]
