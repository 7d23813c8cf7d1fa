"""Several simulated robots in one maze: where each one's body is, for the others to bump into and see.

Each robot keeps its own `SimWorld` (own physics thread, clock and camera); they share one
`SimBodies`, which every world updates after each physics step. A robot's collision disc then
also keeps clear of the others' discs (`clearance_m`), and its camera draws the others' bodies
(`draw_bodies`: an upright cylinder the Burger's size, in that robot's colour) into its depth
and colour images, so each robot's live points show the others.

Thread-safe: the worlds step on their own threads.
"""

from __future__ import annotations

import dataclasses
import math
import threading

import numpy as np
import viser.transforms as vtf

from rf.camera import PinholeCamera

BODY_HEIGHT_M = 0.192  # TurtleBot3 Burger (e-Manual: 138 x 178 x 192 mm)
BODY_RADIUS_M = 0.07  # drawn: the plates' half-width; the collision disc is the robot's own radius_m


@dataclasses.dataclass(frozen=True)
class Body:
    name: str
    x_m: float
    y_m: float
    radius_m: float  # collision disc
    colour: tuple[int, int, int]


class SimBodies:
    """Where every simulated robot of the fleet is (world xy), by name."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._bodies: dict[str, Body] = {}

    def update(self, name: str, body: Body) -> None:
        with self._lock:
            self._bodies[name] = body

    def others(self, name: str) -> list[Body]:
        """Every robot's body but `name`'s."""
        with self._lock:
            return [b for n, b in self._bodies.items() if n != name]

    def nearest(self, name: str, x_m: float, y_m: float) -> tuple[str, float] | None:
        """(name, gap between the discs) of the other robot nearest to `name`'s disc at (x, y)."""
        gaps = [(b.name, math.hypot(x_m - b.x_m, y_m - b.y_m) - b.radius_m) for b in self.others(name)]
        return min(gaps, key=lambda g: g[1], default=None)

    def clearance_m(self, name: str, x_m: float, y_m: float, radius_m: float) -> float:
        """Gap between the disc of `name` at (x, y) and the nearest other robot's disc (inf: none)."""
        return min((math.hypot(x_m - b.x_m, y_m - b.y_m) - radius_m - b.radius_m for b in self.others(name)),
                   default=math.inf)


def draw_bodies(depth_m: np.ndarray, color: np.ndarray, camera: PinholeCamera, T_world_camera: vtf.SE3,
                bodies: list[Body], max_depth_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Depth (H, W) float32 metres (0: none) and colour (H, W, 3) uint8 with each body drawn where
    it is nearer than what the maze put there; new arrays when anything was drawn.

    Each body is an upright cylinder (`BODY_RADIUS_M` × `BODY_HEIGHT_M`, side and top) ray-cast
    only over the pixels its bounding box covers, so a robot out of view or range costs nothing."""
    R = T_world_camera.rotation().as_matrix()
    o = np.asarray(T_world_camera.translation(), np.float64)
    drawn = False
    for body in bodies:
        rect = _pixel_rect(camera, T_world_camera, body, max_depth_m)
        if rect is None:
            continue
        u0, u1, v0, v1 = rect
        u = (np.arange(u0, u1) - camera.cx) / camera.fx
        v = (np.arange(v0, v1) - camera.cy) / camera.fy
        # Ray per pixel in the world, scaled so its optical z is 1: t is then the pixel's depth.
        d = (R[:, 0][None, None, :] * u[None, :, None] + R[:, 1][None, None, :] * v[:, None, None]
             + R[:, 2][None, None, :])  # (h, w, 3)
        t = _cylinder_hit(o, d, body)
        hit = np.isfinite(t) & (t <= max_depth_m)
        if not hit.any():
            continue
        patch = depth_m[v0:v1, u0:u1]
        hit &= (patch == 0) | (t < patch)
        if not hit.any():
            continue
        if not drawn:
            depth_m, color, drawn = depth_m.copy(), color.copy(), True
        depth_m[v0:v1, u0:u1][hit] = t[hit].astype(np.float32)
        shade = 0.6 + 0.4 * np.clip(1.0 - t[hit] / max_depth_m, 0.0, 1.0)  # nearer reads brighter
        color[v0:v1, u0:u1][hit] = (np.asarray(body.colour, np.float64)[None, :] * shade[:, None]).astype(np.uint8)
    return depth_m, color


def _cylinder_hit(o: np.ndarray, d: np.ndarray, body: Body) -> np.ndarray:
    """(h, w) nearest positive ray parameter hitting the body's side or top; inf where none."""
    r, h = BODY_RADIUS_M, BODY_HEIGHT_M
    px, py = o[0] - body.x_m, o[1] - body.y_m
    dx, dy, dz = d[..., 0], d[..., 1], d[..., 2]
    a = dx * dx + dy * dy
    b = 2 * (px * dx + py * dy)
    c = px * px + py * py - r * r
    disc = b * b - 4 * a * c
    with np.errstate(invalid="ignore", divide="ignore"):
        t_side = (-b - np.sqrt(disc)) / (2 * a)
        z_side = o[2] + t_side * dz
        side = (disc >= 0) & (t_side > 0) & (z_side >= 0) & (z_side <= h)
        t_top = (h - o[2]) / dz
        xt, yt = px + t_top * dx, py + t_top * dy
        top = (t_top > 0) & (xt * xt + yt * yt <= r * r)
    t = np.where(side, t_side, np.inf)
    return np.where(top & (t_top < t), t_top, t)


def _pixel_rect(camera: PinholeCamera, T_world_camera: vtf.SE3, body: Body,
                max_depth_m: float) -> tuple[int, int, int, int] | None:
    """(u0, u1, v0, v1) pixels the body's bounding box can cover, clipped to the image; None when
    it is out of view, out of range or behind the camera."""
    r, h = BODY_RADIUS_M, BODY_HEIGHT_M
    corners = np.array([[body.x_m + sx * r, body.y_m + sy * r, z] for sx in (-1, 1) for sy in (-1, 1) for z in (0.0, h)])
    p = _to_camera(T_world_camera, corners)
    z = p[:, 2]
    if z.max() <= 1e-3 or z.min() > max_depth_m + 2 * r:
        return None
    if z.min() <= 1e-3:  # the box straddles the camera plane: the whole image may be covered
        return 0, camera.width, 0, camera.height
    u = camera.fx * p[:, 0] / z + camera.cx
    v = camera.fy * p[:, 1] / z + camera.cy
    u0, u1 = max(0, int(np.floor(u.min()))), min(camera.width, int(np.ceil(u.max())) + 1)
    v0, v1 = max(0, int(np.floor(v.min()))), min(camera.height, int(np.ceil(v.max())) + 1)
    if u0 >= u1 or v0 >= v1:
        return None
    return u0, u1, v0, v1


def _to_camera(T_world_camera: vtf.SE3, points_world: np.ndarray) -> np.ndarray:
    R = T_world_camera.rotation().as_matrix()
    return (points_world - np.asarray(T_world_camera.translation())[None, :]) @ R
