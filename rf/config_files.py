"""The shipped configs, installed with the package and found through `importlib.resources`.

`sim_maze.yaml` (the embedded default `rf serve` uses without `--config`), `sim_fleet.yaml` (three
simulated robots in one maze), `maze.yaml` (the study maze), `turtlebot3_rosbridge.yaml` (Jetson +
ZED Mini, the paper's), `turtlebot3_realsense_oakd.yaml` (stock Burger with a RealSense or OAK-D),
`turtlebot3_zedm_stereo.yaml` (the paper's stereo stream), `turtlebot3_zenoh.yaml` (ROS 2 over
Zenoh; `zenoh/` holds the two-site router configs) and `turtlebot3_opencr.yaml` (real robots: copy
one out with `rf config copy NAME DEST` and edit it).
"""

from __future__ import annotations

import importlib.resources
import pathlib

DEFAULT_APP_CONFIG = "sim_maze.yaml"
DEFAULT_MAZE = "maze.yaml"


def config_dir() -> pathlib.Path:
    """The folder holding the shipped configs (pip installs packages unzipped, so it is a real path).

    The package `rf.configs` is the repository's top-level configs/ (pyproject.toml maps it).
    """
    root = importlib.resources.files("rf.configs")
    if not isinstance(root, pathlib.Path):  # a namespace: a stale rf/configs/ folder shadows configs/
        raise RuntimeError(f"rf.configs is not one folder on the file system ({root!r}): "
                           "install the package unzipped, and remove a stale rf/configs/ left from before configs/ moved")
    return root


def names() -> list[str]:
    """The shipped config files' names, sorted."""
    return sorted(p.name for p in config_dir().glob("*.yaml"))


def packaged(name: str) -> pathlib.Path:
    """The path of the shipped config `name` (e.g. "sim_maze.yaml"); KeyError naming the choices."""
    path = config_dir() / name
    if name not in names():
        raise KeyError(f"no shipped config {name!r}; shipped: {', '.join(names())}")
    return path
