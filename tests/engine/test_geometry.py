import numpy as np
import pytest
import torch

from helpers.synthetic import random_rotations
from tram_engine import geometry as g
from tram_engine.geometry import torch_ops


def test_axis_angle_round_trip_and_known_value(rng):
    aa = rng.normal(size=(200, 3))
    aa *= (rng.uniform(0, np.pi - 1e-3, size=(200, 1)) / np.linalg.norm(aa, axis=1, keepdims=True))
    R = g.axis_angle_to_matrix(aa)
    np.testing.assert_allclose(g.matrix_to_axis_angle(R), aa, atol=1e-9)
    np.testing.assert_allclose(g.axis_angle_to_matrix(np.array([0, 0, np.pi / 2])), g.rz(np.pi / 2), atol=1e-12)
    np.testing.assert_allclose(g.axis_angle_to_matrix(np.zeros(3)), np.eye(3), atol=0)
    # tiny angles stay accurate (Taylor branch)
    np.testing.assert_allclose(g.axis_angle_to_matrix(np.array([1e-6, 0, 0])), g.rx(1e-6), atol=1e-15)


def test_quaternion_round_trip_including_half_turns(rng):
    R = random_rotations(rng, (300,))
    R[:3] = [g.rx(np.pi), g.ry(np.pi), g.rz(np.pi)]
    q = g.matrix_to_quat(R)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1, atol=1e-12)
    np.testing.assert_allclose(g.quat_to_matrix(q), R, atol=1e-10)
    # (w, x, y, z) order: 90 degrees about z
    expected = [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)]
    np.testing.assert_allclose(g.matrix_to_quat(g.rz(np.pi / 2)), expected, atol=1e-12)


def test_quat_continuous_removes_sign_flips(rng):
    R = g.axis_angle_to_matrix(np.linspace(0, 6 * np.pi, 50)[:, None] * np.array([[0, 0, 1.0]]))
    q = g.matrix_to_quat(R)
    assert np.any(np.sum(q[1:] * q[:-1], axis=1) < 0)  # the canonical w>=0 form flips
    qc = g.quat_continuous(q)
    assert np.all(np.sum(qc[1:] * qc[:-1], axis=1) > 0)
    np.testing.assert_allclose(g.quat_to_matrix(qc), R, atol=1e-10)


def test_rot6d_follows_the_hmr2_convention(rng):
    R = random_rotations(rng, (50,))
    x = g.matrix_to_rot6d(R)
    np.testing.assert_allclose(x[:, :3], R[:, :, 0])  # a1 = first column, not interleaved
    np.testing.assert_allclose(g.rot6d_to_matrix(x), R, atol=1e-12)
    noisy = x + rng.normal(scale=0.05, size=x.shape)
    Rn = g.rot6d_to_matrix(noisy)
    np.testing.assert_allclose(np.swapaxes(Rn, 1, 2) @ Rn, np.broadcast_to(np.eye(3), Rn.shape), atol=1e-12)


def test_torch_twins_match_numpy(rng):
    aa = rng.normal(size=(64, 3))
    np.testing.assert_allclose(torch_ops.axis_angle_to_matrix(torch.tensor(aa)).numpy(), g.axis_angle_to_matrix(aa),
                               atol=1e-12)
    x = rng.normal(size=(64, 6))
    np.testing.assert_allclose(torch_ops.rot6d_to_matrix(torch.tensor(x)).numpy(), g.rot6d_to_matrix(x), atol=1e-12)
    q = rng.normal(size=(64, 4))
    np.testing.assert_allclose(torch_ops.quat_to_matrix(torch.tensor(q)).numpy(), g.quat_to_matrix(q), atol=1e-12)
    R = random_rotations(rng, (8,))
    np.testing.assert_allclose(torch_ops.matrix_to_rot6d(torch.tensor(R)).numpy(), g.matrix_to_rot6d(R))


def test_torch_rot6d_is_differentiable():
    x = torch.randn(4, 6, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(torch_ops.rot6d_to_matrix, (x,))


def test_umeyama_recovers_similarity(rng):
    src = rng.normal(size=(100, 3))
    R = random_rotations(rng, ())
    t = np.array([1.0, -2.0, 0.5])
    dst = 2.5 * src @ R.T + t
    T = g.umeyama(src, dst, with_scale=True)
    np.testing.assert_allclose(T.R, R, atol=1e-10)
    np.testing.assert_allclose(T.t, t, atol=1e-10)
    assert T.s == pytest.approx(2.5)
    rigid = g.umeyama(src, dst, with_scale=False)
    assert rigid.s == 1.0
    np.testing.assert_allclose(rigid.R, R, atol=1e-10)  # rotation is scale-independent
    back = T.inverse().apply(dst)
    np.testing.assert_allclose(back, src, atol=1e-10)


def test_umeyama_handles_reflection_case(rng):
    src = rng.normal(size=(30, 3))
    dst = src * np.array([1, 1, -1])  # a mirror: the best rotation must still have det +1
    T = g.umeyama(src, dst, with_scale=False)
    assert np.linalg.det(T.R) == pytest.approx(1.0)


def test_se3_inverse(rng):
    R = random_rotations(rng, (10,))
    t = rng.normal(size=(10, 3))
    T = g.se3_matrix(R, t)
    np.testing.assert_allclose(T @ g.se3_inverse(T), np.broadcast_to(np.eye(4), T.shape), atol=1e-12)


def test_orthonormalize_and_angle(rng):
    R = random_rotations(rng, (20,))
    np.testing.assert_allclose(g.orthonormalize(R + 1e-4 * rng.normal(size=R.shape)), R, atol=1e-3)
    assert g.rotation_angle(g.rx(0.3)) == pytest.approx(0.3)
