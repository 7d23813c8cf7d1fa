"""One composed view: splats, then the live cloud and the robot twin depth-tested against them."""

from __future__ import annotations

import dataclasses
from typing import Literal

import cv2
import numpy as np
import torch
import viser.transforms as vtf

from rf.render.cameras import FollowCameraConfig, RenderCamera
from rf.render.errors import RenderError
from rf.render.points import draw_points
from rf.render.renderer import Renderer
from rf.render.twin import burger_points
from rf.robot.burger_model import DEFAULT_CAMERA_XYZ_M

# Splat depth occludes overlays only where the splats are mostly opaque: a faint fringe at the
# edge of a wall should not swallow the live points seen past it.
OCCLUDING_ALPHA = 0.5


@dataclasses.dataclass(frozen=True)
class FleetTwin:
    """Another robot of the fleet, drawn whole in a render: its pose, colour and camera mount."""

    T_world_base: vtf.SE3
    colour: tuple[int, int, int]  # 0..255, the twin blended half-way toward it (as the 3D view does)
    camera_xyz_m: tuple[float, float, float] = DEFAULT_CAMERA_XYZ_M


@dataclasses.dataclass
class RenderInputs:
    """What the server hands the render endpoint for one request (latest values, not copies).

    renderer:      the registered scene, or None to draw only the overlays over the background.
    points_world:  (N, 3) float32 latest live cloud, world metres, or None.
    point_colors:  (N, 3) uint8 colours of `points_world`.
    T_world_base:  the robot's pose for the twin and the follow view, or None (no twin).
    follow:        the follow-camera placement (shared with the viewer's follow mode).
    layers:        what to draw, of RENDER_LAYERS (the 3D view's layer switches; it also has a trail
                   and a grid, which renders leave out).
    twin_cut_x_m:  draw only the twin's part at x ≤ this (base frame), as the follow view does so
                   the twin never hides the live points; None: the whole twin.
    goals:         goal markers (x_m, y_m, rgb 0..255) on the floor, as the 3D view draws them.
    camera_xyz_m:  where the twin's camera block sits on its base (the configured mount).
    twin_colour:   several robots: this robot's colour (its twin tinted as in the 3D view); None: as built.
    fleet_twins:   the other robots that have a pose, each drawn whole in its colour (the twin layer).
    """

    renderer: Renderer | None
    points_world: np.ndarray | None = None
    point_colors: np.ndarray | None = None
    T_world_base: vtf.SE3 | None = None
    follow: FollowCameraConfig = dataclasses.field(default_factory=FollowCameraConfig)
    background_rgb: tuple[float, float, float] = (0.0, 0.0, 0.0)
    point_radius_px: int = 1
    layers: frozenset[str] = frozenset(("splats", "live", "twin", "goals"))
    twin_cut_x_m: float | None = None
    goals: tuple[tuple[float, float, tuple[int, int, int]], ...] = ()
    camera_xyz_m: tuple[float, float, float] = DEFAULT_CAMERA_XYZ_M
    twin_colour: tuple[int, int, int] | None = None
    fleet_twins: tuple[FleetTwin, ...] = ()


RENDER_LAYERS = ("splats", "live", "twin", "goals")
GOAL_RADIUS_M = 0.08  # the 3D view's goal discs


@dataclasses.dataclass
class Frame:
    """rgb (H, W, 3) uint8; depth (H, W) float32 metres along the optical axis, `inf` = empty.

    The depth is the nearest of the overlays' z-buffer and the splats' expected depth, the latter
    only where the splats are at least `OCCLUDING_ALPHA` opaque (the z-test they pass overlays on).
    """

    rgb: np.ndarray
    depth: np.ndarray


def render_view(inputs: RenderInputs, camera: RenderCamera) -> Frame:
    """Render the scene, the live cloud and the twin from `camera`."""
    if inputs.renderer is not None and "splats" in inputs.layers:
        splats = inputs.renderer.render(camera, inputs.background_rgb)
        rgb = torch.from_numpy(np.clip(splats.rgb, 0.0, 1.0))
        depth = torch.from_numpy(np.where(splats.alpha >= OCCLUDING_ALPHA, splats.depth, np.inf).astype(np.float32))
    else:
        h, w = camera.height, camera.width
        rgb = torch.tensor(inputs.background_rgb, dtype=torch.float32).expand(h, w, 3).clone()
        depth = torch.full((h, w), float("inf"))
    if inputs.points_world is not None and "live" in inputs.layers:
        if inputs.point_colors is None:
            raise RenderError("live points need colours")
        draw_points(rgb, depth, camera, inputs.points_world, inputs.point_colors, inputs.point_radius_px)
    if inputs.goals and "goals" in inputs.layers:
        _draw_goals(rgb, depth, camera, inputs.goals)
    if "twin" in inputs.layers:
        if inputs.T_world_base is not None:
            _draw_twin(rgb, depth, camera, inputs.T_world_base, inputs.twin_cut_x_m, inputs.camera_xyz_m, inputs.twin_colour)
        for other in inputs.fleet_twins:  # never cut: the follow view cuts only the robot it follows
            _draw_twin(rgb, depth, camera, other.T_world_base, None, other.camera_xyz_m, other.colour)
    return Frame(rgb=(rgb.numpy() * 255.0 + 0.5).astype(np.uint8), depth=depth.numpy())


def _draw_twin(rgb: torch.Tensor, depth: torch.Tensor, camera: RenderCamera, T_world_base: vtf.SE3,
               cut_x_m: float | None, camera_xyz_m: tuple[float, float, float],
               colour: tuple[int, int, int] | None = None) -> None:  # fmt: skip
    """The Burger proxy at `T_world_base` (only x ≤ `cut_x_m` when given), blended half-way toward
    `colour` when given, headlight-shaded, discs sized to close its surfaces."""
    twin = burger_points(camera_xyz_m=camera_xyz_m)
    keep = twin.points_base[:, 0] <= cut_x_m if cut_x_m is not None else slice(None)
    albedo = twin.colors[keep] if colour is None else 0.5 * twin.colors[keep] + 0.5 * np.asarray(colour, np.float32) / 255.0
    M = T_world_base.as_matrix()
    p_world = twin.points_base[keep] @ M[:3, :3].T + M[:3, 3]  # (N, 3)
    n_world = twin.normals_base[keep] @ M[:3, :3].T
    to_eye = camera.position_world - p_world
    dist = np.linalg.norm(to_eye, axis=1).clip(1e-6)
    shade = 0.35 + 0.65 * np.abs(np.sum(n_world * to_eye, axis=1)) / dist  # (N,)
    colors = np.clip(albedo * shade[:, None], 0.0, 1.0).astype(np.float32)
    _draw_surface(rgb, depth, camera, p_world, colors, twin.spacing_m)


def _draw_goals(rgb: torch.Tensor, depth: torch.Tensor, camera: RenderCamera,
                goals: tuple[tuple[float, float, tuple[int, int, int]], ...], spacing_m: float = 0.01) -> None:  # fmt: skip
    """Each goal as a floor disc of radius GOAL_RADIUS_M just above z = 0, in its colour."""
    g = np.arange(-GOAL_RADIUS_M, GOAL_RADIUS_M + 1e-9, spacing_m)
    dx, dy = (a.ravel() for a in np.meshgrid(g, g))
    inside = dx**2 + dy**2 <= GOAL_RADIUS_M**2
    disc = np.stack([dx[inside], dy[inside], np.full(int(inside.sum()), 0.01)], axis=1)  # (K, 3)
    points = np.concatenate([disc + [x, y, 0.0] for x, y, _ in goals]).astype(np.float32)
    colors = np.repeat(np.array([c for _, _, c in goals], np.float32) / 255.0, len(disc), axis=0)
    _draw_surface(rgb, depth, camera, points, colors, spacing_m)


def _draw_surface(rgb: torch.Tensor, depth: torch.Tensor, camera: RenderCamera, p_world: np.ndarray,
                  colors: np.ndarray, spacing_m: float) -> None:  # fmt: skip
    """Points sampled `spacing_m` apart on a surface, as discs just large enough to close it."""
    z = (p_world - camera.position_world) @ camera.T_world_camera.rotation().as_matrix()[:, 2]
    radius = np.ceil(0.6 * camera.intrinsics.fx * spacing_m / np.maximum(z, 1e-3)).astype(np.int64)
    draw_points(rgb, depth, camera, p_world, colors, radius)


def encode(frame: Frame, fmt: Literal["png", "jpeg"] = "png", quality: int = 90) -> bytes:
    """PNG (lossless, deterministic) or JPEG (`quality` 1..100) bytes of the colour image."""
    bgr = cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR)
    if fmt == "png":
        ok, buf = cv2.imencode(".png", bgr)
    elif fmt == "jpeg":
        if not 1 <= quality <= 100:
            raise RenderError(f"JPEG quality must be 1..100, got {quality}")
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    else:
        raise RenderError(f"image format must be png or jpeg, got {fmt!r}")
    if not ok:
        raise RenderError(f"could not encode a {frame.rgb.shape} image as {fmt}")
    return buf.tobytes()
