"""`rf render SCENE (--look-at EX EY EZ TX TY TZ | --pose X Y Z QW QX QY QZ | --inria-camera FILE INDEX) -o OUT`.

Renders a 3DGS file headlessly (CPU, or CUDA when torch sees one). `--T-world-scene YAML`
registers the file first (a mapping {scale, rotation_wxyz, translation}, bare or under a
`T_world_scene` key); poses and look-at points are then in the world frame.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import numpy as np


def register(sub: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    """Add `rf render` to the `rf` parser."""
    p = sub.add_parser("render", help="render a 3DGS scene to an image, headless", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    p.add_argument("scene", type=pathlib.Path, help=".ply (INRIA or compressed), .splat or .spz")
    view = p.add_mutually_exclusive_group(required=True)
    view.add_argument("--look-at", nargs=6, type=float, metavar=("EX", "EY", "EZ", "TX", "TY", "TZ"),
                      help="camera at eye E looking at target T (world metres, +z up)")  # fmt: skip
    view.add_argument("--pose", nargs=7, type=float, metavar=("X", "Y", "Z", "QW", "QX", "QY", "QZ"),
                      help="T_world_camera: position and camera-to-world quaternion, OpenCV optical axes")  # fmt: skip
    view.add_argument("--inria-camera", nargs=2, metavar=("CAMERAS_JSON", "INDEX"),
                      help="an entry of an INRIA cameras.json (its own size and focal lengths)")  # fmt: skip
    p.add_argument("--width", type=int, default=1280)
    p.add_argument("--height", type=int, default=720)
    p.add_argument("--fov", type=float, default=60.0, help="vertical field of view, degrees")
    p.add_argument("--background", nargs=3, type=float, default=(0.0, 0.0, 0.0), metavar=("R", "G", "B"))
    p.add_argument("--T-world-scene", dest="T_world_scene", type=pathlib.Path, help="YAML similarity registering the file")
    p.add_argument("--device", default=None, help="torch device (default: cuda if available, else cpu)")
    p.add_argument("-o", "--output", type=pathlib.Path, required=True, help="image to write (.png or .jpg)")
    p.set_defaults(func=run)


def _load_T_world_scene(path: pathlib.Path | None):
    import yaml

    from rf.frames import Sim3

    if path is None:
        return None
    data = yaml.safe_load(path.read_text())
    if isinstance(data, dict) and "T_world_scene" in data:
        data = data["T_world_scene"]
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping {{scale, rotation_wxyz, translation}}")
    return Sim3.from_config(data)


def run(args: argparse.Namespace) -> int:
    from rf.render.cameras import RenderCamera
    from rf.render.errors import RenderError
    from rf.render.renderer import Renderer
    from rf.render.view import RenderInputs, encode, render_view
    from rf.scene.io import SceneFileError, load_scene
    from rf.scene.transform import transform_scene

    suffix = args.output.suffix.lower()
    if suffix not in (".png", ".jpg", ".jpeg"):
        print(f"rf render: output must be .png or .jpg, got {args.output}", file=sys.stderr)
        return 2
    if not args.output.parent.is_dir():  # before the render, not after it as an errno
        print(f"rf render: cannot write {args.output}: folder {args.output.parent} does not exist", file=sys.stderr)
        return 2
    try:
        T_world_scene = _load_T_world_scene(args.T_world_scene)
        scene = load_scene(args.scene)
        if T_world_scene is not None:
            scene = transform_scene(scene, T_world_scene)
        if args.inria_camera:
            entries = json.loads(pathlib.Path(args.inria_camera[0]).read_text())
            camera = RenderCamera.from_inria(entries[int(args.inria_camera[1])], T_world_scene)
        else:
            intrinsics = RenderCamera.intrinsics_from_fov(args.width, args.height, args.fov)
            if args.look_at:
                camera = RenderCamera.look_at(args.look_at[:3], args.look_at[3:], intrinsics)
            else:
                camera = RenderCamera.from_xyz_wxyz(args.pose[:3], args.pose[3:], intrinsics)
        renderer = Renderer(scene, device=args.device)
        started = time.perf_counter()
        frame = render_view(RenderInputs(renderer, background_rgb=tuple(args.background)), camera)
        elapsed = time.perf_counter() - started
        args.output.write_bytes(encode(frame, "png" if suffix == ".png" else "jpeg"))
    except (SceneFileError, RenderError, ValueError, OSError, IndexError, KeyError) as exc:
        print(f"rf render: {exc}", file=sys.stderr)
        return 2
    drawn = float(np.isfinite(frame.depth).mean())
    print(f"{args.output}: {camera.width}x{camera.height}, {scene.count} Gaussians on {renderer.device}, "
          f"{elapsed * 1000:.0f} ms, {drawn:.0%} of pixels drawn")  # fmt: skip
    return 0
