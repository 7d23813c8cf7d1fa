"""3DGS scenes: file formats, registration to the world, clean-up, arrays for viser."""

from rf.scene.gaussians import SH_C0, GaussianScene

__all__ = ["SH_C0", "GaussianScene"]
