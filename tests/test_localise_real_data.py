"""The registration wiring on real depth: Redwood frame 1 registered to frame 0's cloud.

Frame 0's points become the map (one small opaque Gaussian each, through `build_target`), frame 1
is thinned and given covariances as the localiser does (`prepare_source`), and small_gicp's GICP
(all 6 DoF: a hand-held camera) starts from the true relative pose perturbed by 3.6 cm and 1.5°.
It must recover trajectory.log's relative pose within 1 cm and 0.5°.
"""

from __future__ import annotations

import json
import math
import pathlib

import cv2
import numpy as np
import pytest
import small_gicp
import viser.transforms as vtf

from rf.camera import PinholeCamera
from rf.fusion import FusionConfig, FusionPipeline, PoseBuffer
from rf.links.base import RgbdFrame
from rf.localise import LocaliseConfig, TargetConfig, build_target
from rf.localise.localiser import prepare_source
from rf.scene.gaussians import GaussianScene


@pytest.fixture(scope="module")
def redwood(fixtures_dir: pathlib.Path) -> dict:
    root = fixtures_dir / "rgbd" / "redwood"
    info = json.loads((root / "camera_primesense.json").read_text())
    K = np.asarray(info["intrinsic_matrix"], dtype=np.float64).reshape(3, 3).T  # stored column-major
    cam = PinholeCamera.from_K(K, info["width"], info["height"])
    rows = [line.split() for line in (root / "trajectory.log").read_text().splitlines() if line.strip()]
    poses = [np.array(rows[5 * k + 1 : 5 * k + 5], dtype=np.float64) for k in range(len(rows) // 5)]
    pipeline = FusionPipeline(FusionConfig(max_points=1_000_000, max_range_m=3.0), vtf.SE3.identity(),
                              vtf.SE3.identity(), PoseBuffer())
    clouds = []
    for i in range(2):  # each frame in its own camera frame
        depth = cv2.imread(str(root / "depth" / f"0000{i}.png"), cv2.IMREAD_UNCHANGED)
        clouds.append(pipeline.fuse(RgbdFrame(1.0, depth, 0.001, cam, None, "rgb", vtf.SE3.identity())).points_world)
    return {"poses": poses, "clouds": clouds}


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
def test_redwood_frame1_registers_to_frame0(redwood: dict, sign: float) -> None:
    P0, P1 = redwood["poses"]
    T_0_1 = vtf.SE3.from_matrix(np.linalg.inv(P0) @ P1)  # camera 1 in camera 0, from trajectory.log
    config = LocaliseConfig()
    target = build_target(_as_scene(redwood["clouds"][0]), TargetConfig())
    source = prepare_source(redwood["clouds"][1], config)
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
