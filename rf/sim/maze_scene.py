"""The maze as a 3D Gaussian Splatting scene: flat textured discs on every visible surface.

Gaussians are spread over the exposed part of each surface (area × per-kind density from the
maze's `splats` section) on a jittered grid drawn from a seed, each a disc lying in its surface (local
x, y along the surface's u, v axes, local z along its outward normal, with a tiny std-dev there).
Colours come from the same `SurfaceTexture` as the simulated camera, so the splats and the live
points agree. Everything is vectorised: 200k Gaussians take well under a second.
"""

from __future__ import annotations

import math

import numpy as np
import viser.transforms as vtf

from rf.scene.gaussians import SH_C0, GaussianScene
from rf.sim.geometry import MazeGeometry, SurfaceKind, build_geometry
from rf.sim.maze import MazeConfig
from rf.sim.texture import SurfaceTexture

_OVERSAMPLE = 1.25  # extra candidates per round for the ones buried in a neighbouring box


def _density(maze: MazeConfig, kind: np.ndarray) -> np.ndarray:
    d = maze.splats.density
    table = {
        SurfaceKind.FLOOR: d.floor,
        SurfaceKind.CEILING: d.ceiling,
        SurfaceKind.SIDE: d.side,
        SurfaceKind.TOP: d.top,
        SurfaceKind.ROOM: d.room,
    }
    return np.array([table[SurfaceKind(int(k))] for k in kind])


def _surface_rotations(g: MazeGeometry) -> np.ndarray:
    """(S, 4) float32 wxyz: local x → u axis, local y → v axis (flipped if needed), local z → normal."""
    S = g.surface_count
    R = np.zeros((S, 3, 3))
    rows = np.arange(S)
    R[rows, g.u_axis, 0] = 1.0
    R[rows, g.normal_axis, 2] = g.normal_sign
    R[rows, g.v_axis, 1] = 1.0
    R[:, :, 1] *= np.sign(np.linalg.det(R))[:, None]  # keep a proper rotation
    return np.stack([vtf.SO3.from_matrix(m).wxyz for m in R]).astype(np.float32)


def build_maze_scene(maze: MazeConfig, n_gaussians: int = 200_000, seed: int = 0) -> GaussianScene:
    """`n_gaussians` flat textured Gaussians on the maze's visible surfaces, in the world frame."""
    if not isinstance(n_gaussians, (int, np.integer)) or n_gaussians < 1:
        raise ValueError(f"n_gaussians must be a positive integer, got {n_gaussians!r}")
    g = build_geometry(maze)
    texture = SurfaceTexture(g)
    rng = np.random.default_rng(seed)
    ids = np.flatnonzero(g.visible)
    weight = g.area()[ids] * _density(maze, g.kind[ids])
    if weight.sum() <= 0:
        raise ValueError("every visible surface has zero splat density")
    share = weight / weight.sum()  # (S',) fraction of the Gaussians per surface
    # Jittered-grid (stratified) samples per surface cover it evenly — far fewer holes than
    # independent uniform samples of the same count — then the buried ones are dropped and the
    # total is made exactly `n_gaussians` (random extras removed, or random fill-ins added).
    s, u, v = _stratified(g, ids, share * n_gaussians, rng)
    ok = g.exposed(s, g.surface_points(s, u, v))
    s, u, v = s[ok], u[ok], v[ok]
    if s.shape[0] > n_gaussians:
        keep = np.sort(rng.choice(s.shape[0], size=n_gaussians, replace=False))
        s, u, v = s[keep], u[keep], v[keep]
    while s.shape[0] < n_gaussians:
        draw = int((n_gaussians - s.shape[0]) * _OVERSAMPLE) + 64
        sd = ids[rng.choice(ids.shape[0], size=draw, p=share)]
        ud = g.u_range[sd, 0] + rng.random(draw) * (g.u_range[sd, 1] - g.u_range[sd, 0])
        vd = g.v_range[sd, 0] + rng.random(draw) * (g.v_range[sd, 1] - g.v_range[sd, 0])
        ok = g.exposed(sd, g.surface_points(sd, ud, vd))
        take = min(int(ok.sum()), n_gaussians - s.shape[0])
        s = np.concatenate([s, sd[ok][:take]])
        u = np.concatenate([u, ud[ok][:take]])
        v = np.concatenate([v, vd[ok][:take]])

    means = g.surface_points(s, u, v).astype(np.float32)  # (N, 3)
    # In-plane std-dev from the mean spacing of the surface's Gaussians (spacing = sqrt(area / n)).
    per_surface = np.bincount(s, minlength=g.surface_count)
    exposed_area = g.area() * np.where(g.kind == SurfaceKind.FLOOR, _floor_free_fraction(g), 1.0)
    spacing = np.sqrt(exposed_area / np.maximum(per_surface, 1))  # (S,)
    sigma = maze.splats.spread * spacing[s]
    log_scales = np.empty((s.shape[0], 3), dtype=np.float32)
    log_scales[:, 0] = np.log(sigma)
    log_scales[:, 1] = np.log(sigma)
    log_scales[:, 2] = math.log(maze.splats.thickness_m)
    quats = _surface_rotations(g)[s]  # (N, 4)
    rgb = texture.rgb(s, u, v).astype(np.float32) / 255.0  # (N, 3)
    opacity_logit = math.log(maze.splats.opacity / (1 - maze.splats.opacity))
    return GaussianScene(
        means=means,
        log_scales=log_scales,
        quats_wxyz=quats,
        opacity_logits=np.full(s.shape[0], opacity_logit, dtype=np.float32),
        sh_dc=((rgb - 0.5) / SH_C0).astype(np.float32),
        sh_rest=np.zeros((s.shape[0], 0, 3), dtype=np.float32),
    )


def _stratified(
    g: MazeGeometry, ids: np.ndarray, counts: np.ndarray, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """About `counts[i]` jittered-grid samples on surface `ids[i]`: (surface, u, v), each (M,)."""
    parts_s, parts_u, parts_v = [], [], []
    for sid, count in zip(ids, counts):
        (u0, u1), (v0, v1) = g.u_range[sid], g.v_range[sid]
        aspect = (u1 - u0) / (v1 - v0)
        nu = max(1, int(round(math.sqrt(count * aspect))))
        nv = max(1, int(round(count / nu)))
        iu, iv = (a.ravel() for a in np.meshgrid(np.arange(nu), np.arange(nv)))  # (nu·nv,)
        parts_u.append(u0 + (iu + rng.random(iu.shape[0])) * (u1 - u0) / nu)
        parts_v.append(v0 + (iv + rng.random(iv.shape[0])) * (v1 - v0) / nv)
        parts_s.append(np.full(iu.shape[0], sid))
    return np.concatenate(parts_s), np.concatenate(parts_u), np.concatenate(parts_v)


def _floor_free_fraction(g: MazeGeometry) -> float:
    """Share of the floor not under a maze box."""
    nb = len(g.maze.boxes)  # the maze's boxes come first, then the room walls
    footprint = np.prod(g.box_max_xy[:nb] - g.box_min_xy[:nb], axis=1).sum()
    return 1.0 - footprint / (4 * g.room_half_xy[0] * g.room_half_xy[1])
