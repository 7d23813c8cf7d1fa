"""What the config names, made real: the robot link, the facility's splats, the goal routes."""

from __future__ import annotations

import logging

import viser.transforms as vtf

from rf.config import AppConfig, MazeSceneConfig
from rf.goals import GoalPoint, GoalsConfig
from rf.links.base import RobotLink
from rf.scene.gaussians import GaussianScene

log = logging.getLogger(__name__)


def make_link(config: AppConfig, T_base_camera: vtf.SE3, sim_bodies=None, name: str = "burger",
              colour: tuple[int, int, int] = (230, 120, 30)) -> RobotLink:
    """The link the config's `link.type` names; a simulated one shares `sim_bodies`
    (`rf.sim.bodies.SimBodies`) with the fleet's other simulated robots, as `name` in `colour`."""
    link = config.link
    if link.type == "sim":
        from rf.sim.link import SimLink

        return SimLink(link, T_base_camera, maze=_maze(config), bodies=sim_bodies, name=name, colour=colour)
    if link.type == "replay":
        from rf.links.replay import ReplayLink

        return ReplayLink(link, link.file if link.file.is_absolute() else config.base_dir / link.file)
    if link.type == "rosbridge":
        from rf.links.rosbridge import RosbridgeLink

        if "camera_mount" in config.robot.model_fields_set and link.tf_static_topic is not None:
            log.info("robot.camera_mount is configured: it overrides the robot's %s", link.tf_static_topic)
            link = link.model_copy(update={"tf_static_topic": None})
        return RosbridgeLink(link)
    if link.type == "zenoh":
        from rf.links.zenoh_link import ZenohLink

        if "camera_mount" in config.robot.model_fields_set and link.tf_static_topic is not None:
            log.info("robot.camera_mount is configured: it overrides the robot's %s", link.tf_static_topic)
            link = link.model_copy(update={"tf_static_topic": None})
        return ZenohLink(link)
    from rf.links.opencr import OpencrLink

    return OpencrLink(link)


def _maze(config: AppConfig):
    from rf.sim.maze import load_maze

    if config.link.type != "sim":  # e.g. a replay of a sim session showing the maze as splats
        return load_maze()  # the shipped maze
    return load_maze(config.link.maze_path(config.base_dir))


def load_world_scene(config: AppConfig) -> GaussianScene | None:
    """The registered scene in the world frame: the file at `scene.path` moved by `T_world_scene`,
    or the generated sim maze (the default with the sim link); None when there is no scene."""
    scene_cfg = config.scene
    if not scene_cfg.enabled:
        return None
    if scene_cfg.path is not None:
        from rf.scene.io import load_scene
        from rf.scene.transform import transform_scene

        return transform_scene(load_scene(scene_cfg.path), scene_cfg.T_world_scene.to_sim3())
    maze_cfg = scene_cfg.maze
    if maze_cfg is None and config.link.type == "sim":
        maze_cfg = MazeSceneConfig()
    if maze_cfg is None:
        return None
    from rf.sim.maze_scene import build_maze_scene

    return build_maze_scene(_maze(config), maze_cfg.n_gaussians, maze_cfg.seed)


def routes_for(config: AppConfig) -> GoalsConfig:
    """The configured routes, or with the sim link and none configured, the maze's study routes."""
    if config.goals.routes or config.link.type != "sim":
        return config.goals
    maze = _maze(config)
    routes = {name: [GoalPoint(x_m=g.x_m, y_m=g.y_m) for g in route.goals] for name, route in maze.routes.items()}
    return GoalsConfig(radius_m=maze.goal_tolerance.position_m, routes=routes)
