"""`rf sim export-scene | run | snapshot`: the simulated maze from the command line.

Errors (bad config, bad arguments, unwritable files) print one line on stderr and exit with 2.
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys
import time
from typing import Callable

import cv2
import numpy as np
import pydantic

from rf import config_files
from rf.frames import camera_mount, se2_to_se3
from rf.sim.config import SimLinkConfig
from rf.sim.maze import SimConfigError, describe_validation_error, load_maze


def register(sub: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    """Add `rf sim ...` to the `rf` parser."""
    p = sub.add_parser("sim", help="the simulated TurtleBot3 in the study maze")
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])
    sim = p.add_subparsers(dest="sim_command", metavar="SIM_COMMAND")

    e = sim.add_parser("export-scene", help="write the maze as a 3DGS scene (INRIA PLY, world frame)")
    e.add_argument("out", help="output .ply (or .splat)")
    e.add_argument("--gaussians", type=int, default=200_000, help="number of Gaussians (default 200000)")
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--maze", help="maze file (default: the shipped maze.yaml)")
    e.set_defaults(func=_guarded(_export_scene))

    r = sim.add_parser("run", help="simulate up to N seconds (no wall clock unless --realtime), driving to the route's goals in order; print state each second and events")
    r.add_argument("--seconds", type=float, default=30.0)
    r.add_argument("--route", default="A")
    r.add_argument("--maze", help="maze file (default: the shipped maze.yaml)")
    r.add_argument("--idle", action="store_true", help="do not drive: the robot stays put")
    r.add_argument("--realtime", action="store_true", help="pace the simulation with the wall clock")
    r.add_argument("--json", action="store_true", help="one JSON object per line instead of text")
    r.set_defaults(func=_guarded(_run))

    s = sim.add_parser("snapshot", help="render the sim camera to colour and depth PNGs")
    s.add_argument("--out", default="frame.png", help="colour PNG; depth goes to <stem>_depth.png")
    s.add_argument("--route", default="A", help="default pose: this route's start")
    s.add_argument("--pose", type=float, nargs=3, metavar=("X_M", "Y_M", "YAW_RAD"), help="base pose in the world")
    s.add_argument("--height", type=float, default=0.16, help="camera height above the floor, m")
    s.add_argument("--forward", type=float, default=0.08, help="camera ahead of the base centre, m")
    s.add_argument("--pitch-down", type=float, default=0.0, help="camera pitch, rad (down positive)")
    s.add_argument("--size", type=int, nargs=2, default=(1280, 720), metavar=("W", "H"))
    s.add_argument("--maze", help="maze file (default: the shipped maze.yaml)")
    s.set_defaults(func=_guarded(_snapshot))


def _guarded(func: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    def run(args: argparse.Namespace) -> int:
        try:
            return func(args)
        except pydantic.ValidationError as exc:
            print(f"rf sim: {describe_validation_error(exc)}", file=sys.stderr)
            return 2
        except (SimConfigError, ValueError, OSError) as exc:
            print(f"rf sim: {exc}", file=sys.stderr)
            return 2

    return run


def _export_scene(args: argparse.Namespace) -> int:
    from rf.scene.io import save_scene
    from rf.sim.maze_scene import build_maze_scene

    maze = load_maze(args.maze)
    t0 = time.perf_counter()
    scene = build_maze_scene(maze, n_gaussians=args.gaussians, seed=args.seed)
    save_scene(scene, args.out)
    lo, hi = scene.bounds()
    print(f"wrote {scene.count} Gaussians to {args.out} in {time.perf_counter() - t0:.2f} s; "
          f"bounds {[round(float(c), 3) for c in lo]} .. {[round(float(c), 3) for c in hi]} (world frame, z up)")  # fmt: skip
    return 0


def _run(args: argparse.Namespace) -> int:
    from rf.sim.driver import goal_command
    from rf.sim.world import SimWorld

    if not (math.isfinite(args.seconds) and args.seconds > 0):
        raise ValueError(f"--seconds must be positive, got {args.seconds}")
    config = SimLinkConfig(route=args.route, maze=str(pathlib.Path(args.maze).resolve()) if args.maze else config_files.DEFAULT_MAZE, camera={"enabled": False})
    world = SimWorld(config, camera_mount(0.08, 0.0, 0.16), epoch_s=time.time())
    dt = 1.0 / config.physics_hz
    next_print = 0.0
    wall0 = time.monotonic()
    emit = (lambda obj: print(json.dumps(obj))) if args.json else (lambda obj: print(_text(obj)))
    while world.sim_time_s < args.seconds - 1e-9:
        if not args.idle:
            world.command(*goal_command(world))
        for item in world.step(dt):
            if item.topic == "events":
                ev = item.message
                emit({"event": ev.kind, "t_s": round(world.sim_time_s, 3), "message": ev.message, **ev.data})
                if ev.kind == "sim_goal_reached" and ev.data.get("last") and not args.idle:
                    emit({"state": True, **_rounded(world.state())})
                    return 0
        if world.sim_time_s + 1e-9 >= next_print:
            next_print += 1.0
            emit({"state": True, **_rounded(world.state())})
        if args.realtime:
            time.sleep(max(0.0, wall0 + world.sim_time_s - time.monotonic()))
    return 0


def _rounded(state: dict) -> dict:
    return {k: (round(v, 3) if isinstance(v, float) else v) for k, v in state.items()}


def _text(obj: dict) -> str:
    if "event" in obj:
        return f"[{obj['t_s']:7.2f} s] {obj['event']}: {obj['message']}"
    return (f"t={obj['t_s']:6.1f} s  x={obj['x_m']:+.3f} y={obj['y_m']:+.3f} yaw={obj['yaw_rad']:+.2f}  "
            f"v={obj['linear_mps']:.2f} w={obj['angular_rps']:+.2f}  contact={obj['in_contact']}  "
            f"next={obj['next_goal']}")  # fmt: skip


def _snapshot(args: argparse.Namespace) -> int:
    from rf.sim.camera import SimCamera
    from rf.sim.config import SimCameraConfig
    from rf.sim.geometry import build_geometry
    from rf.sim.texture import SurfaceTexture

    maze = load_maze(args.maze)
    if args.pose is not None:
        x, y, yaw = args.pose
    else:
        if args.route not in maze.routes:
            raise SimConfigError(f"route {args.route!r} is not in the maze (routes: {sorted(maze.routes)})")
        start = maze.routes[args.route].start
        x, y, yaw = start.x_m, start.y_m, start.yaw_rad
    width, height = args.size
    cam_cfg = SimCameraConfig(width=width, height=height)
    geometry = build_geometry(maze)
    camera = SimCamera(geometry, SurfaceTexture(geometry), cam_cfg.intrinsics(), cam_cfg.min_depth_m, cam_cfg.max_depth_m)
    T_world_camera = se2_to_se3(x, y, yaw) @ camera_mount(args.forward, 0.0, args.height, args.pitch_down)
    view = camera.render(T_world_camera)
    out = pathlib.Path(args.out)
    depth_out = out.with_name(out.stem + "_depth.png")
    # Depth PNG: colour-mapped over the sensor range, black = no reading.
    scaled = np.clip(view.depth_m / cam_cfg.max_depth_m * 255, 0, 255).astype(np.uint8)
    depth_vis = cv2.applyColorMap(scaled, cv2.COLORMAP_TURBO)
    depth_vis[view.depth_m == 0] = 0
    for path, image in ((out, cv2.cvtColor(view.color, cv2.COLOR_RGB2BGR)), (depth_out, depth_vis)):
        if not cv2.imwrite(str(path), image):
            raise OSError(f"cannot write {path}")
    valid = view.depth_m[view.depth_m > 0]
    print(f"wrote {out} and {depth_out} ({width}x{height}) from base pose ({x:.3f}, {y:.3f}, {yaw:.3f}); "
          f"depth {valid.min() if valid.size else 0:.3f}..{valid.max() if valid.size else 0:.3f} m, "
          f"{valid.size / view.depth_m.size:.0%} valid")  # fmt: skip
    return 0
