"""Live depth → world points: each RGB-D frame becomes coloured world points, placed with the
robot's pose at the frame's capture time and thinned to what a browser can draw at camera rate.

    poses = PoseBuffer.from_config(cfg)                    # odometry history
    link.odometry.subscribe(poses.add)
    pipe = FusionPipeline(cfg, T_base_camera, T_world_odom, poses)
    pipe.clouds.subscribe(viewer.show_live_cloud)          # called on the fusion worker thread
    pipe.start()
    link.rgbd.subscribe(pipe.submit)                       # latest wins, never a queue
    link.points.subscribe(pipe.submit)
    ...
    pipe.stats                                             # frames in / fused / dropped by reason
    pipe.close()

`pipe.fuse(frame)` does the same synchronously (tests, offline tools).
"""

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
