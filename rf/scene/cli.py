"""`rf info`, `rf convert`, `rf clean`, `rf register`: 3DGS files from the command line.

Errors (bad files, bad arguments, degenerate pairs) print one line on stderr and exit with 2.
"""

from __future__ import annotations

import argparse
import csv
import sys
from typing import Callable

import numpy as np
import yaml

from rf.scene import clean
from rf.scene.io import SceneFileError, load_scene, save_scene
from rf.scene.registration import RegistrationError, register_points
from rf.scene.up_axis import estimate_up_axis

PAIR_COLUMNS = ("scene_x", "scene_y", "scene_z", "world_x", "world_y", "world_z")


def register(sub: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    """Add this subsystem's sub-commands to the `rf` parser."""
    p = sub.add_parser("info", help="count, SH degree, bounds and estimated up axis of a 3DGS file")
    p.add_argument("file")
    p.set_defaults(func=_guarded(_info))

    p = sub.add_parser("convert", help="convert between 3DGS formats (read .ply/.splat/.spz, write .ply/.splat)")
    p.add_argument("input")
    p.add_argument("output")
    p.set_defaults(func=_guarded(_convert))

    p = sub.add_parser("clean", help="crop, prune by opacity, remove floaters, drop SH bands")
    p.add_argument("input")
    p.add_argument("output")
    p.add_argument("--crop", type=float, nargs=6, metavar=("XMIN", "YMIN", "ZMIN", "XMAX", "YMAX", "ZMAX"),
                   help="keep centres inside this box (scene metres)")  # fmt: skip
    p.add_argument("--min-opacity", type=float, help="keep Gaussians at least this opaque (0..1)")
    p.add_argument("--remove-outliers", action="store_true", help="drop statistical outliers (floaters)")
    p.add_argument("--outlier-k", type=int, default=16, help="neighbours for --remove-outliers (default 16)")
    p.add_argument("--outlier-std", type=float, default=2.0,
                   help="std-devs above the mean neighbour distance that make an outlier (default 2)")  # fmt: skip
    p.add_argument("--sh-degree", type=int, choices=range(4), help="keep SH bands up to this degree")
    p.set_defaults(func=_guarded(_clean))

    p = sub.add_parser("register", help="T_world_scene (YAML for the config) from scene↔world point pairs")
    p.add_argument("--pairs", required=True, help=f"CSV with columns {','.join(PAIR_COLUMNS)}")
    p.set_defaults(func=_guarded(_register))


def _guarded(command: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    """Turn the errors a user can cause into one stderr line and exit code 2."""

    def run(args: argparse.Namespace) -> int:
        try:
            return command(args)
        except (SceneFileError, RegistrationError, ValueError, OSError) as exc:
            print(f"rf {args.command}: error: {exc}", file=sys.stderr)
            return 2

    return run


def _info(args: argparse.Namespace) -> int:
    scene = load_scene(args.file)
    lo, hi = scene.bounds()
    print(f"file:       {args.file}")
    print(f"gaussians:  {scene.count}")
    print(f"sh_degree:  {scene.sh_degree}")
    print(f"bounds_min: [{lo[0]:.4f}, {lo[1]:.4f}, {lo[2]:.4f}]")
    print(f"bounds_max: [{hi[0]:.4f}, {hi[1]:.4f}, {hi[2]:.4f}]")
    if scene.count >= 10:
        up = estimate_up_axis(scene)
        vec = ", ".join(f"{v:.3f}" for v in up.up)
        print(f"up_axis:    {up.label}  [{vec}]  (flatness {up.flatness:.2f}, skew {up.skew:.2f}; an estimate)")
    else:
        print("up_axis:    unknown (too few Gaussians)")
    return 0


def _convert(args: argparse.Namespace) -> int:
    scene = load_scene(args.input)
    save_scene(scene, args.output)
    print(f"wrote {scene.count} Gaussians (SH degree {scene.sh_degree}) to {args.output}")
    return 0


def _clean(args: argparse.Namespace) -> int:
    scene = load_scene(args.input)
    steps = [f"read {scene.count}"]
    if args.crop is not None:
        scene = clean.crop_box(scene, args.crop[:3], args.crop[3:])
        steps.append(f"crop → {scene.count}")
    if args.min_opacity is not None:
        scene = clean.prune_opacity(scene, args.min_opacity)
        steps.append(f"opacity ≥ {args.min_opacity} → {scene.count}")
    if args.remove_outliers:
        scene = clean.remove_floaters(scene, args.outlier_k, args.outlier_std)
        steps.append(f"outliers → {scene.count}")
    if args.sh_degree is not None:
        scene = clean.drop_sh(scene, args.sh_degree)
        steps.append(f"SH degree {scene.sh_degree}")
    save_scene(scene, args.output)
    print("; ".join(steps) + f"; wrote {args.output}")
    return 0


def read_pairs(path: str) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) scene points and (N, 3) world points from a CSV with `PAIR_COLUMNS`."""
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        missing = [c for c in PAIR_COLUMNS if c not in (reader.fieldnames or [])]
        if missing:
            raise ValueError(f"{path}: missing columns {', '.join(missing)}")
        rows = []
        for line, row in enumerate(reader, start=2):
            try:
                rows.append([float(row[c]) for c in PAIR_COLUMNS])
            except (TypeError, ValueError):
                raise ValueError(f"{path}: line {line} has a missing or non-numeric value") from None
    data = np.array(rows, dtype=np.float64).reshape(-1, 6)
    return data[:, :3], data[:, 3:]


def _meaningful(sim3: dict) -> dict:
    """Digits a measured registration carries: scale to 1 ppm, rotation to ~1e-6 rad, translation
    to 0.1 mm (hand-measured pairs are good to millimetres at best)."""
    return {
        "scale": float(f"{sim3['scale']:.6g}"),
        "rotation_wxyz": [round(v, 6) for v in sim3["rotation_wxyz"]],
        "translation": [round(v, 4) for v in sim3["translation"]],
    }


def _register(args: argparse.Namespace) -> int:
    scene_points, world_points = read_pairs(args.pairs)
    result = register_points(scene_points, world_points)
    print(yaml.safe_dump({"T_world_scene": _meaningful(result.T_world_scene.to_config())}, sort_keys=False), end="")
    print(f"# rms_residual_m: {result.rms_m:.4f} over {len(result.residuals_m)} pairs "
          f"(max {float(result.residuals_m.max()):.4f})")  # fmt: skip
    return 0
