"""Shared pieces of the localiser tests: the maze's registration target and small sim cameras."""

from __future__ import annotations

import functools

from rf.localise import RegistrationTarget, TargetConfig, build_target
from rf.sim.maze import load_maze
from rf.sim.maze_scene import build_maze_scene

SMALL_CAMERA = {"width": 320, "height": 180, "rate_hz": 10, "depth_noise_m_at_1m": 0.002}


@functools.cache
def maze_target() -> RegistrationTarget:
    """The default 200k-Gaussian maze scene's target (built once per test session)."""
    return build_target(build_maze_scene(load_maze(), 200_000, seed=0), TargetConfig())
