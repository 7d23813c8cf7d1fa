"""EWA splatting: 3D Gaussians in the world → 2D image-plane Gaussians (Zwicker et al. 2001).

Follows the INRIA 3DGS forward pass (and gsplat's `_torch_impl.py`): the world covariance Σ is
carried into the camera by W (the rotation of `T_camera_world`) and onto the image by the
Jacobian J of the perspective map at the Gaussian's centre, Σ2D = J W Σ Wᵀ Jᵀ, plus a 0.3-pixel²
low-pass on the diagonal so that every splat covers at least about one pixel.
"""

from __future__ import annotations

import dataclasses

import torch

LOW_PASS_PX2 = 0.3  # pixel² added to the 2D covariance's diagonal (anti-aliasing dilation)
MIN_ALPHA = 1.0 / 255.0  # contributions below this are skipped, as in 3DGS


@dataclasses.dataclass
class Projected:
    """The visible Gaussians of one view, M of them (indices into the scene).

    ids:      (M,) int64 scene index.
    depth:    (M,) float32 camera-space z, metres.
    mean2d:   (M, 2) float32 pixel coordinates (x right, y down; pixel centres at integers).
    conic:    (M, 3) float32 inverse 2D covariance (a, b, c) = [[a, b], [b, c]], 1/pixel².
    radius:   (M,) float32 pixel radius beyond which the splat's alpha is below 1/255.
    opacity:  (M,) float32.
    """

    ids: torch.Tensor
    depth: torch.Tensor
    mean2d: torch.Tensor
    conic: torch.Tensor
    radius: torch.Tensor
    opacity: torch.Tensor

    @property
    def count(self) -> int:
        return int(self.ids.shape[0])


def project(
    means: torch.Tensor,
    covars: torch.Tensor,
    opacities: torch.Tensor,
    R_camera_world: torch.Tensor,
    t_camera_world: torch.Tensor,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    width: int,
    height: int,
    near_m: float,
    far_m: float,
) -> Projected:
    """Project and cull.

    means (N, 3), covars (N, 3, 3), opacities (N,) in the world; R_camera_world (3, 3) and
    t_camera_world (3,) the world → camera transform. Gaussians are dropped when their centre is
    not in (near_m, far_m) along the optical axis, their opacity is below 1/255, their 2D
    covariance is degenerate, or their footprint (centre ± radius, so the margin is each splat's
    own extent) misses the image.
    """
    p_cam = means @ R_camera_world.T + t_camera_world  # (N, 3)
    z = p_cam[:, 2]
    keep = (z > near_m) & (z < far_m) & (opacities >= MIN_ALPHA)
    ids = torch.nonzero(keep).squeeze(1)  # (M,)
    p_cam, z, opac = p_cam[ids], z[ids], opacities[ids]

    # The Jacobian is evaluated at the centre clamped to 1.3× the field of view (as 3DGS does) so
    # splats far outside the image do not blow up into huge ellipses.
    lim_x_pos = (width - cx) / fx + 0.3 * width / (2 * fx)
    lim_x_neg = cx / fx + 0.3 * width / (2 * fx)
    lim_y_pos = (height - cy) / fy + 0.3 * height / (2 * fy)
    lim_y_neg = cy / fy + 0.3 * height / (2 * fy)
    tx = z * (p_cam[:, 0] / z).clamp(-lim_x_neg, lim_x_pos)
    ty = z * (p_cam[:, 1] / z).clamp(-lim_y_neg, lim_y_pos)
    zeros = torch.zeros_like(z)
    J = torch.stack(
        [fx / z, zeros, -fx * tx / (z * z), zeros, fy / z, -fy * ty / (z * z)], dim=-1
    ).reshape(-1, 2, 3)  # (M, 2, 3)
    JW = J @ R_camera_world  # (M, 2, 3)
    cov2d = JW @ covars[ids] @ JW.transpose(1, 2)  # (M, 2, 2)
    a = cov2d[:, 0, 0] + LOW_PASS_PX2
    b = cov2d[:, 0, 1]
    c = cov2d[:, 1, 1] + LOW_PASS_PX2
    det = a * c - b * b
    ok = det > 1e-12
    inv_det = 1.0 / torch.where(ok, det, torch.ones_like(det))
    conic = torch.stack([c * inv_det, -b * inv_det, a * inv_det], dim=-1)  # (M, 3)

    # Extent: the largest eigenvalue λ of Σ2D gives the major axis; alpha = o·exp(-r²/2λ) falls
    # to 1/255 at r = sqrt(2 ln(255 o) λ) (≤ 3.33σ; the classic fixed 3σ would cut opaque splats).
    mid = 0.5 * (a + c)
    lam = mid + torch.sqrt((mid * mid - det).clamp_min(0.1))
    sigmas = torch.sqrt(2.0 * torch.log((opac / MIN_ALPHA).clamp_min(1.0)))
    radius = torch.ceil(sigmas * torch.sqrt(lam))

    u = fx * p_cam[:, 0] / z + cx
    v = fy * p_cam[:, 1] / z + cy
    on_image = (u + radius >= 0) & (u - radius <= width - 1) & (v + radius >= 0) & (v - radius <= height - 1)
    ok = ok & on_image & (radius > 0)
    sel = torch.nonzero(ok).squeeze(1)
    return Projected(
        ids=ids[sel],
        depth=z[sel],
        mean2d=torch.stack([u, v], dim=-1)[sel],
        conic=conic[sel],
        radius=radius[sel],
        opacity=opac[sel],
    )

