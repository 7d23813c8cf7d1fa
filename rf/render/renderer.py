"""`Renderer`: a `GaussianScene` kept as torch tensors on one device, rendered from any camera.

The device is CUDA when `torch.cuda.is_available()` and the CPU otherwise; the code path is the
same torch code on both (tests run the CPU one). The scene is converted once — activated
opacities, unit quaternions, 3D covariances, SH coefficients with the DC term first — and reused
for every frame.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from rf.render.cameras import RenderCamera
from rf.render.errors import RenderError
from rf.render.projection import project
from rf.render.rasterizer import RasterSettings, RasterStats, rasterize
from rf.render.sh import sh_to_rgb
from rf.scene.gaussians import GaussianScene
from rf.scene.viser_arrays import covariances

MAX_IMAGE_SIDE_PX = 16384


def default_device() -> torch.device:
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


@dataclasses.dataclass(frozen=True)
class RenderSettings:
    """Clipping planes (metres along the optical axis) and the rasteriser's tiling."""

    near_m: float = 0.05
    far_m: float = 1000.0
    raster: RasterSettings = RasterSettings()


@dataclasses.dataclass
class SplatImage:
    """One rendered view, on the CPU.

    rgb:   (H, W, 3) float32 linear colour over the background (not clipped; clip to encode).
    depth: (H, W) float32 expected depth in metres along the optical axis, `inf` where empty.
    alpha: (H, W) float32 accumulated opacity of the splats in [0, 1).
    """

    rgb: np.ndarray
    depth: np.ndarray
    alpha: np.ndarray
    stats: RasterStats


class Renderer:
    """Headless 3DGS renderer of one scene (in the world frame: register it before)."""

    def __init__(
        self,
        scene: GaussianScene,
        device: torch.device | str | None = None,
        settings: RenderSettings = RenderSettings(),
    ) -> None:
        try:
            self.device = torch.device(device) if device is not None else default_device()
        except RuntimeError as exc:
            raise RenderError(f"unknown torch device {device!r}: {exc}") from None
        if self.device.type == "cuda" and not torch.cuda.is_available():
            raise RenderError(f"device {device!r} asked for, but torch sees no CUDA GPU")
        self.settings = settings
        self.count = scene.count
        self.sh_degree = scene.sh_degree

        def t(a: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(np.ascontiguousarray(a), dtype=torch.float32, device=self.device)

        self.means = t(scene.means)  # (N, 3)
        self.opacities = t(scene.opacities)  # (N,)
        self.covars = t(covariances(scene))  # (N, 3, 3) world metres²
        self.sh = torch.cat([t(scene.sh_dc)[:, None, :], t(scene.sh_rest)], dim=1)  # (N, (d+1)², 3)
        finite = torch.isfinite(self.means).all(1) & torch.isfinite(self.covars).flatten(1).all(1)
        finite &= torch.isfinite(self.sh).flatten(1).all(1) & torch.isfinite(self.opacities)
        # A non-finite Gaussian (a corrupt file) would poison every pixel it touches: drop it.
        self.opacities = torch.where(finite, self.opacities, torch.zeros_like(self.opacities))
        self.means = torch.where(finite[:, None], self.means, torch.zeros_like(self.means))
        self.covars = torch.where(finite[:, None, None], self.covars, torch.zeros_like(self.covars))
        self.sh = torch.where(finite[:, None, None], self.sh, torch.zeros_like(self.sh))

    def render(self, camera: RenderCamera, background_rgb: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> SplatImage:
        """Render the splats seen by `camera` over a background colour (RGB in [0, 1])."""
        k = camera.intrinsics
        if not (0 < k.width <= MAX_IMAGE_SIDE_PX and 0 < k.height <= MAX_IMAGE_SIDE_PX):
            raise RenderError(f"image size {k.width}x{k.height} is outside 1..{MAX_IMAGE_SIDE_PX} pixels a side")
        bg = np.asarray(background_rgb, dtype=np.float32)
        if bg.shape != (3,) or not np.all(np.isfinite(bg)):
            raise RenderError(f"background must be 3 finite numbers, got {background_rgb!r}")
        T_cw = camera.T_camera_world.as_matrix()
        R = torch.as_tensor(T_cw[:3, :3], dtype=torch.float32, device=self.device)
        tr = torch.as_tensor(T_cw[:3, 3], dtype=torch.float32, device=self.device)
        with torch.inference_mode():
            proj = project(
                self.means, self.covars, self.opacities, R, tr,
                k.fx, k.fy, k.cx, k.cy, k.width, k.height, self.settings.near_m, self.settings.far_m,
            )  # fmt: skip
            cam_pos = torch.as_tensor(camera.position_world, dtype=torch.float32, device=self.device)
            colors = sh_to_rgb(self.sh[proj.ids], self.means[proj.ids], cam_pos)  # (M, 3)
            out = rasterize(
                proj, colors, k.width, k.height, torch.as_tensor(bg, device=self.device), self.settings.raster
            )
        return SplatImage(
            rgb=out.rgb.cpu().numpy(),
            depth=out.depth.cpu().numpy(),
            alpha=out.alpha.cpu().numpy(),
            stats=out.stats,
        )
