"""Similarity transforms of scenes (positions, covariances, SH) and registration from point pairs."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.special
import viser.transforms as vtf
from hypothesis import given, settings
from hypothesis import strategies as st

from rf.frames import Sim3
from rf.scene.registration import RegistrationError, register_points
from rf.scene.sh import eval_sh, rotate_sh, sh_rest_basis, sh_rotation_matrices
from rf.scene.synthetic import random_scene
from rf.scene.transform import transform_scene
from rf.scene.viser_arrays import covariances

angles = st.floats(-math.pi, math.pi, allow_nan=False)


def _sim3(roll: float, pitch: float, yaw: float, scale: float, t: tuple[float, float, float]) -> Sim3:
    return Sim3(scale, vtf.SO3.from_rpy_radians(roll, pitch, yaw), np.array(t, dtype=np.float64))


sim3s = st.builds(
    _sim3, angles, angles, angles, st.floats(0.05, 20.0),
    st.tuples(*[st.floats(-100, 100, allow_nan=False)] * 3),
)  # fmt: skip


@settings(max_examples=30, deadline=None)
@given(T=sim3s)
def test_positions_and_covariances_follow_the_similarity(T: Sim3) -> None:
    scene = random_scene(64, 1, seed=1)
    out = transform_scene(scene, T)
    assert np.allclose(out.means, T.apply(scene.means), atol=1e-4 * (1 + np.abs(T.translation).max()))
    R = T.rotation.as_matrix()
    expected = T.scale**2 * np.einsum("ij,njk,lk->nil", R, covariances(scene).astype(np.float64), R)
    got = covariances(out).astype(np.float64)
    # float32 products: error relative to each matrix's largest entry, not entry by entry.
    size = np.abs(expected).max(axis=(1, 2), keepdims=True)
    assert np.all(np.abs(got - expected) <= 1e-5 * size)
    assert np.allclose(out.log_scales, scene.log_scales + math.log(T.scale), atol=1e-5)
    assert np.array_equal(out.opacity_logits, scene.opacity_logits)
    assert np.array_equal(out.sh_dc, scene.sh_dc)


@settings(max_examples=30, deadline=None)
@given(T=sim3s, degree=st.integers(1, 3), seed=st.integers(0, 1000))
def test_colour_seen_along_d_before_equals_colour_along_Rd_after(T: Sim3, degree: int, seed: int) -> None:
    scene = random_scene(50, degree, seed=seed)
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(50, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    out = transform_scene(scene, T)
    before = eval_sh(scene.sh_dc, scene.sh_rest, d)
    after = eval_sh(out.sh_dc, out.sh_rest, d @ T.rotation.as_matrix().T)
    assert np.allclose(after, before, atol=2e-5)


def test_sh_actually_changes_and_untransformed_directions_differ() -> None:
    """The property above is not trivially met: without rotating SH, colours along R·d differ."""
    scene = random_scene(200, 3, seed=3)
    T = _sim3(0.4, -0.9, 2.1, 1.0, (0, 0, 0))
    R = T.rotation.as_matrix()
    d = np.random.default_rng(0).normal(size=(200, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    unrotated = eval_sh(scene.sh_dc, scene.sh_rest, d @ R.T)
    assert np.max(np.abs(unrotated - eval_sh(scene.sh_dc, scene.sh_rest, d))) > 0.05


def test_sh_rotation_matrices_are_orthogonal_and_compose() -> None:
    R1 = vtf.SO3.from_rpy_radians(0.3, 0.2, -1.0).as_matrix()
    R2 = vtf.SO3.from_rpy_radians(-1.1, 0.7, 0.4).as_matrix()
    for D1, D2, D12 in zip(sh_rotation_matrices(R1, 3), sh_rotation_matrices(R2, 3), sh_rotation_matrices(R2 @ R1, 3)):
        assert np.allclose(D1 @ D1.T, np.eye(len(D1)), atol=1e-10)
        assert np.allclose(D2 @ D1, D12, atol=1e-10)
    # Band 1 is the Cartesian rotation itself in the basis (-y, z, -x).
    P = np.array([[0, -1, 0], [0, 0, 1], [-1, 0, 0]], dtype=np.float64)
    assert np.allclose(sh_rotation_matrices(R1, 1)[0], P @ R1 @ P.T, atol=1e-10)


def test_eval_sh_matches_3dgs_degree_1_formula_and_clamps() -> None:
    dc = np.array([[0.2, -0.1, 0.0]], np.float32)
    rest = np.array([[[0.1, 0.2, 0.3], [0.0, -0.2, 0.1], [0.5, 0.0, -0.4]]], np.float32)
    d = np.array([0.6, 0.0, 0.8])
    C0, C1 = 0.28209479177387814, 0.4886025119029199
    expected = 0.5 + C0 * dc[0] - C1 * d[1] * rest[0, 0] + C1 * d[2] * rest[0, 1] - C1 * d[0] * rest[0, 2]
    assert np.allclose(eval_sh(dc, rest, d)[0], np.maximum(expected, 0), atol=1e-6)
    assert eval_sh(np.full((1, 3), -5, np.float32), np.zeros((1, 0, 3), np.float32), d).max() == 0.0
    assert sh_rest_basis(np.eye(3), 3).shape == (3, 15)


def test_sh_basis_equals_scipys_real_harmonics_without_condon_shortley_phase() -> None:
    # An oracle independent of the shared formulas (numpy and torch both use rf.scene.sh's):
    # 3DGS's basis is the real SH, m = -l..l, without the (-1)^m phase scipy includes.
    rng = np.random.default_rng(4)
    d = rng.normal(size=(40, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    theta, phi = np.arccos(d[:, 2]), np.arctan2(d[:, 1], d[:, 0])
    columns = []
    for l in range(1, 4):
        for m in range(-l, l + 1):
            Y = scipy.special.sph_harm_y(l, abs(m), theta, phi)  # complex, Condon-Shortley phase
            real = Y.real if m == 0 else math.sqrt(2) * (Y.imag if m < 0 else Y.real)
            columns.append(real)  # (-1)^m · (-1)^m: the phase cancels
    np.testing.assert_allclose(sh_rest_basis(d, 3), np.stack(columns, axis=1), atol=1e-12)


def test_transform_then_inverse_restores_scene() -> None:
    scene = random_scene(300, 3, seed=5)
    T = _sim3(1.0, -0.3, 0.5, 3.5, (2.0, -1.0, 0.25))
    back = transform_scene(transform_scene(scene, T), T.inverse())
    assert np.allclose(back.means, scene.means, atol=1e-5)
    size = np.abs(covariances(scene)).max(axis=(1, 2), keepdims=True)
    assert np.all(np.abs(covariances(back) - covariances(scene)) <= 1e-4 * size)
    assert np.allclose(back.sh_rest, scene.sh_rest, atol=1e-5)
    assert np.allclose(back.log_scales, scene.log_scales, atol=1e-5)


def test_transform_does_not_modify_input() -> None:
    scene = random_scene(20, 2)
    copy = random_scene(20, 2)
    transform_scene(scene, _sim3(0.1, 0.2, 0.3, 2.0, (1, 2, 3)))
    assert all(np.array_equal(getattr(scene, f), getattr(copy, f)) for f in ("means", "quats_wxyz", "sh_rest"))


def test_rotate_sh_leaves_degree_zero_alone() -> None:
    empty = np.zeros((4, 0, 3), np.float32)
    assert rotate_sh(empty, np.eye(3)).shape == (4, 0, 3)


# ---------------------------------------------------------------- registration


def test_registration_recovers_known_sim3_from_noisy_pairs() -> None:
    rng = np.random.default_rng(11)
    truth = _sim3(0.2, -1.3, 2.4, 0.37, (4.0, -2.0, 1.5))
    scene_pts = rng.uniform(-5, 5, (40, 3))
    noise_m = 0.002
    world_pts = truth.apply(scene_pts) + rng.normal(0, noise_m, (40, 3))
    result = register_points(scene_pts, world_pts)
    T = result.T_world_scene
    assert abs(T.scale - truth.scale) < 1e-3 * truth.scale
    angle = np.linalg.norm((T.rotation.inverse() @ truth.rotation).log())
    assert angle < 1e-3
    assert np.allclose(T.translation, truth.translation, atol=5e-3)
    # The residual is the noise: |n| of 3-D Gaussian noise has rms √3·σ (minus the fit's 7 dof).
    assert 0.5 * math.sqrt(3) * noise_m < result.rms_m < 1.2 * math.sqrt(3) * noise_m
    assert result.residuals_m.shape == (40,)


def test_registration_is_exact_for_exact_pairs_and_minimal_count() -> None:
    truth = _sim3(0.0, 0.0, 1.0, 2.0, (1.0, 0.0, 0.0))
    scene_pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype=np.float64)
    result = register_points(scene_pts, truth.apply(scene_pts))
    assert result.rms_m < 1e-12
    assert np.allclose(result.T_world_scene.as_matrix(), truth.as_matrix(), atol=1e-12)


def test_registration_never_returns_a_reflection() -> None:
    rng = np.random.default_rng(2)
    p = rng.normal(size=(10, 3))
    result = register_points(p, p * np.array([1, 1, -1]))  # a mirror image
    assert np.linalg.det(result.T_world_scene.rotation.as_matrix()) > 0.99
    assert result.rms_m > 0.1  # a mirror cannot be fitted by a rotation


@pytest.mark.parametrize(
    ("scene_pts", "world_pts", "match"),
    [
        (np.zeros((2, 3)), np.zeros((2, 3)), "at least 3"),
        (np.c_[np.arange(5.0), 2 * np.arange(5.0), np.zeros(5)], np.random.default_rng(0).normal(size=(5, 3)), "collinear"),
        (np.random.default_rng(0).normal(size=(5, 3)), np.ones((5, 3)), "collinear"),
        (np.zeros((4, 3)), np.zeros((5, 3)), "expected two"),
        (np.full((4, 3), np.nan), np.zeros((4, 3)), "NaN"),
    ],
)
def test_registration_refuses_degenerate_input(scene_pts: np.ndarray, world_pts: np.ndarray, match: str) -> None:
    with pytest.raises(RegistrationError, match=match):
        register_points(scene_pts, world_pts)
