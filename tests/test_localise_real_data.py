"""The registration wiring on real depth: Redwood frame 1 registered to frame 0's cloud.

Frame 0's points become the map (one small opaque Gaussian each, through `build_target`), frame 1
is thinned and given covariances as the localiser does (`prepare_source`), and small_gicp's GICP
(all 6 DoF: a hand-held camera) starts from the true relative pose perturbed by 3.6 cm and 1.5°.
It must recover trajectory.log's relative pose within 1 cm and 0.5°.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import small_gicp
import viser.transforms as vtf

from rf.fusion import FusionConfig, FusionPipeline, PoseBuffer
from rf.links.base import RgbdFrame
from rf.localise import LocaliseConfig, TargetConfig, build_target
from rf.localise.localiser import prepare_source
from rf.scene.gaussians import GaussianScene
from test_fusion_real_data import redwood  # noqa: F401  (the fixture: intrinsics, poses, depth images)


@pytest.fixture(scope="module")
def clouds(redwood: dict) -> list[np.ndarray]:
    """Each Redwood frame's points in its own camera frame."""
    pipeline = FusionPipeline(FusionConfig(max_points=1_000_000, max_range_m=3.0), vtf.SE3.identity(),
                              vtf.SE3.identity(), PoseBuffer())
    return [pipeline.fuse(RgbdFrame(1.0, d, 0.001, redwood["cam"], None, "rgb", vtf.SE3.identity())).points_world
            for d in redwood["depth"]]


def _as_scene(points: np.ndarray) -> GaussianScene:
    n = points.shape[0]
    return GaussianScene(
        means=points.astype(np.float32),
        log_scales=np.full((n, 3), math.log(0.005), np.float32),
        quats_wxyz=np.tile(np.array([1, 0, 0, 0], np.float32), (n, 1)),
        opacity_logits=np.full(n, 4.0, np.float32),
        sh_dc=np.zeros((n, 3), np.float32),
        sh_rest=np.zeros((n, 0, 3), np.float32),
    )


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_redwood_frame1_registers_to_frame0(redwood: dict, clouds: list[np.ndarray], sign: float) -> None:
    P0, P1 = redwood["poses"]
    T_0_1 = vtf.SE3.from_matrix(np.linalg.inv(P0) @ P1)  # camera 1 in camera 0, from trajectory.log
    config = LocaliseConfig()
    target = build_target(_as_scene(clouds[0]), TargetConfig())
    source = prepare_source(clouds[1], config)
    assert source.size() > 500
    perturb = vtf.SE3.from_rotation_and_translation(
        vtf.SO3.from_rpy_radians(0.01 * sign, -0.015 * sign, 0.02 * sign), np.array([0.03, -0.02, 0.01]) * sign
    )
    init = T_0_1 @ perturb
    result = small_gicp.align(target.cloud, source, target.tree, init.as_matrix(), "GICP",
                              max_correspondence_distance=config.max_correspondence_m, max_iterations=50)
    assert result.converged
    error = T_0_1.inverse() @ vtf.SE3.from_matrix(result.T_target_source)
    start_error = T_0_1.inverse() @ init
    assert np.linalg.norm(start_error.translation()) > 0.03
    assert np.linalg.norm(error.translation()) < 0.01
    assert np.degrees(np.linalg.norm(error.rotation().log())) < 0.5
