"""`GaussianScene`: one in-memory type for every 3DGS file format.

Values are kept in the INRIA training parametrisation so that a PLY round trip is exact:
log scales, opacity logits and raw SH coefficients. The activated values are properties.
"""

from __future__ import annotations

import dataclasses

import numpy as np

SH_C0 = 0.28209479177387814  # Y_0^0 = 1 / (2 sqrt(pi))


def sh_rest_count(degree: int) -> int:
    """Number of SH coefficients of degree 1..`degree` per colour channel (0, 3, 8, 15)."""
    return (degree + 1) ** 2 - 1


def sh_degree_from_rest_count(count: int) -> int:
    """Inverse of `sh_rest_count`; raises ValueError for a count that is no SH degree 0..3."""
    for degree in range(4):
        if sh_rest_count(degree) == count:
            return degree
    raise ValueError(f"{count} higher-order SH coefficients per channel is not SH degree 0..3")


@dataclasses.dataclass
class GaussianScene:
    """N anisotropic 3D Gaussians.

    means:          (N, 3) float32, metres, in the scene's frame (world once registered).
    log_scales:     (N, 3) float32, natural log of the standard deviation along each local axis.
    quats_wxyz:     (N, 4) float32, local-to-scene rotation, as stored (not necessarily unit).
    opacity_logits: (N,)   float32, opacity = sigmoid(logit).
    sh_dc:          (N, 3) float32, degree-0 SH coefficient per RGB channel.
    sh_rest:        (N, K, 3) float32, SH coefficients of degree 1..d, coefficient-major with
                    RGB innermost, K = (d + 1)^2 - 1 (0, 3, 8 or 15).
    """

    means: np.ndarray
    log_scales: np.ndarray
    quats_wxyz: np.ndarray
    opacity_logits: np.ndarray
    sh_dc: np.ndarray
    sh_rest: np.ndarray

    def __post_init__(self) -> None:
        n = self.means.shape[0] if self.means.ndim == 2 else -1
        expected = {
            "means": (n, 3),
            "log_scales": (n, 3),
            "quats_wxyz": (n, 4),
            "opacity_logits": (n,),
            "sh_dc": (n, 3),
        }
        for name, shape in expected.items():
            value = getattr(self, name)
            if value.shape != shape:
                raise ValueError(f"{name} has shape {value.shape}, expected {shape}")
            if value.dtype != np.float32:
                raise ValueError(f"{name} has dtype {value.dtype}, expected float32")
        rest = self.sh_rest
        if rest.ndim != 3 or rest.shape[0] != n or rest.shape[2] != 3 or rest.dtype != np.float32:
            raise ValueError(f"sh_rest has shape {rest.shape} ({rest.dtype}), expected (N, K, 3) float32")
        sh_degree_from_rest_count(rest.shape[1])

    @property
    def count(self) -> int:
        return int(self.means.shape[0])

    def __len__(self) -> int:
        return self.count

    @property
    def sh_degree(self) -> int:
        return sh_degree_from_rest_count(self.sh_rest.shape[1])

    @property
    def scales(self) -> np.ndarray:
        """(N, 3) float32 standard deviations, metres."""
        return np.exp(self.log_scales)

    @property
    def opacities(self) -> np.ndarray:
        """(N,) float32 in (0, 1)."""
        return (1.0 / (1.0 + np.exp(-self.opacity_logits))).astype(np.float32)

    @property
    def rgb(self) -> np.ndarray:
        """(N, 3) float32 view-independent (DC) colour, clipped to [0, 1]."""
        return np.clip(0.5 + SH_C0 * self.sh_dc, 0.0, 1.0)

    @property
    def unit_quats_wxyz(self) -> np.ndarray:
        """(N, 4) float32 normalised quaternions (identity where a stored one is zero)."""
        norm = np.linalg.norm(self.quats_wxyz, axis=1, keepdims=True)
        out = np.where(norm > 0, self.quats_wxyz / np.where(norm > 0, norm, 1), 0).astype(np.float32)
        out[norm[:, 0] == 0, 0] = 1.0
        return out

    def subset(self, index: np.ndarray) -> "GaussianScene":
        """The Gaussians selected by a boolean mask or an index array (copies)."""
        return GaussianScene(
            means=self.means[index],
            log_scales=self.log_scales[index],
            quats_wxyz=self.quats_wxyz[index],
            opacity_logits=self.opacity_logits[index],
            sh_dc=self.sh_dc[index],
            sh_rest=self.sh_rest[index],
        )

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned (min, max) of the centres, each (3,) float32."""
        if self.count == 0:
            return np.zeros(3, np.float32), np.zeros(3, np.float32)
        return self.means.min(axis=0), self.means.max(axis=0)
