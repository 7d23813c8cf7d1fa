"""Localisation against the splat map (REP-105's map → odom) and change highlighting.

    target = build_target(scene, cfg.target, scene_path)        # once at start-up, cached
    loc = Localiser(cfg, target, T_world_odom_start, T_base_camera, poses)
    pipe = FusionPipeline(fusion_cfg, T_base_camera, loc.T_world_odom, poses)
    pipe.clouds.subscribe(loc.submit)                            # latest wins, off the teleop path
    loc.start()
    ...
    loc.T_world_odom()      # the correction the twin, goals, viewer, renderer and state use
    loc.state()             # tracking | degenerate | lost | off, fitness, information, age
    ChangeMarker(target, cfg.changes).mark(cloud)   # points the map does not explain
"""

from rf.localise.changes import ChangeMarker
from rf.localise.config import ChangeConfig, LocaliseConfig, TargetConfig
from rf.localise.localiser import Localiser, LocaliserState, Registration
from rf.localise.target import RegistrationTarget, build_target

__all__ = [
    "ChangeConfig",
    "ChangeMarker",
    "Localiser",
    "LocaliserState",
    "LocaliseConfig",
    "Registration",
    "RegistrationTarget",
    "TargetConfig",
    "build_target",
]
