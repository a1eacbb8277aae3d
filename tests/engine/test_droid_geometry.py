"""SE(3) and the projective ops of the torch DROID backend, checked numerically (float64)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from tram_engine.camera.droid import lie, projective

D = torch.float64


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _random_poses(n, gen, rot=1.0, trans=1.0):
    xi = torch.cat([trans * torch.randn(n, 3, generator=gen, dtype=D),
                    rot * torch.randn(n, 3, generator=gen, dtype=D)], -1)
    return lie.exp(xi)


@pytest.fixture
def gen():
    return torch.Generator().manual_seed(7)


def test_exp_matches_scipy_and_matrix_exponential(gen):
    xi = torch.randn(20, 6, generator=gen, dtype=D)
    T = lie.exp(xi)
    R_ref = Rotation.from_rotvec(xi[:, 3:].numpy()).as_matrix()
    assert np.allclose(lie.quat_to_matrix(T[:, 3:]).numpy(), R_ref, atol=1e-12)
    # the 4x4 matrix exponential of the twist
    twist = torch.zeros(20, 4, 4, dtype=D)
    twist[:, :3, :3] = lie.skew(xi[:, 3:])
    twist[:, :3, 3] = xi[:, :3]
    assert torch.allclose(lie.to_matrix(T), torch.linalg.matrix_exp(twist), atol=1e-12)


@pytest.mark.parametrize("scale", [1.0, 1e-3, 1e-6, 0.0])
def test_log_exp_round_trips_including_tiny_angles(gen, scale):
    xi = torch.randn(50, 6, generator=gen, dtype=D)
    xi[:, 3:] *= scale
    xi[:, 3:] = xi[:, 3:].clamp(-1.5, 1.5)  # |phi| < pi so log is the inverse of exp
    assert torch.allclose(lie.log(lie.exp(xi)), xi, atol=1e-10)
    T = _random_poses(50, gen)
    assert torch.allclose(lie.to_matrix(lie.exp(lie.log(T))), lie.to_matrix(T), atol=1e-10)


def test_log_exp_in_float32_near_identity(gen):
    xi = 1e-3 * torch.randn(100, 6, generator=gen)
    back = lie.log(lie.exp(xi))
    assert (back - xi).abs().max() < 1e-7


def test_compose_inverse_act_agree_with_matrices(gen):
    a, b = _random_poses(10, gen), _random_poses(10, gen)
    Ma, Mb = lie.to_matrix(a), lie.to_matrix(b)
    assert torch.allclose(lie.to_matrix(lie.compose(a, b)), Ma @ Mb, atol=1e-12)
    assert torch.allclose(lie.to_matrix(lie.inverse(a)), torch.linalg.inv(Ma), atol=1e-12)
    p = torch.randn(10, 3, generator=gen, dtype=D)
    assert torch.allclose(lie.act(a, p), (Ma[:, :3, :3] @ p[..., None])[..., 0] + Ma[:, :3, 3], atol=1e-12)
    R = lie.quat_to_matrix(a[:, 3:])
    assert torch.allclose(lie.to_matrix(lie.from_Rt(R, a[:, :3])), Ma, atol=1e-12)


def test_adjoint_identity(gen):
    T = _random_poses(10, gen)
    xi = 0.3 * torch.randn(10, 6, generator=gen, dtype=D)
    lhs = lie.compose(lie.compose(T, lie.exp(xi)), lie.inverse(T))
    rhs = lie.exp(lie.adjoint(T, xi))
    assert torch.allclose(lie.to_matrix(lhs), lie.to_matrix(rhs), atol=1e-11)
    assert torch.allclose((lie.adjoint_matrix(T) @ xi[..., None])[..., 0], lie.adjoint(T, xi), atol=1e-12)


def test_interpolate_ends_and_midpoint(gen):
    a, b = _random_poses(4, gen, rot=0.5), _random_poses(4, gen, rot=0.5)
    s = torch.tensor([0.0, 1.0, 0.5, 0.5], dtype=D)
    out = lie.interpolate(a, b, s)
    assert torch.allclose(lie.to_matrix(out[0]), lie.to_matrix(a[0]), atol=1e-12)
    assert torch.allclose(lie.to_matrix(out[1]), lie.to_matrix(b[1]), atol=1e-12)
    # two half steps from a make b
    half = lie.compose(out[2], lie.inverse(a[2]))
    assert torch.allclose(lie.to_matrix(lie.compose(half, out[2])), lie.to_matrix(b[2]), atol=1e-10)


def _scene(gen, n=3, h=6, w=8):
    poses = _random_poses(n, gen, rot=0.05, trans=0.1)
    disps = 0.2 + 0.5 * torch.rand(n, h, w, generator=gen, dtype=D)
    K = torch.tensor([[6.0, 6.5, 3.6, 2.4]], dtype=D).repeat(n, 1)
    return poses, disps, K


def test_unproject_project_round_trip(gen):
    _, disps, K = _scene(gen)
    P = projective.unproject(disps, K)
    uv = projective.project(P, K)
    assert torch.allclose(uv, projective.pixel_grid(6, 8, D).expand_as(uv), atol=1e-12)
    # identity motion: zero flow; a pure translation along x moves pixels by fx * tx * disparity
    ii = jj = torch.tensor([0])
    flow, valid = projective.induced_flow(lie.identity((3,), D), disps, K, ii, jj)
    assert valid.all() and flow.abs().max() < 1e-12
    poses = lie.identity((3,), D)
    poses[1, 0] = 0.1
    flow, _ = projective.induced_flow(poses, disps, K, torch.tensor([0]), torch.tensor([1]))
    assert torch.allclose(flow[0, ..., 0], K[0, 0] * 0.1 * disps[0], atol=1e-12)
    assert flow[0, ..., 1].abs().max() < 1e-12


def test_reprojection_jacobians_match_finite_differences(gen):
    poses, disps, K = _scene(gen)
    ii, jj = torch.tensor([0, 1, 2, 0]), torch.tensor([1, 0, 1, 2])
    coords, valid, Ji, Jj, Jz = projective.reproject(poses, disps, K, ii, jj, jacobians=True)
    assert valid.all()
    eps = 1e-6
    for e in range(len(ii)):
        i, j = int(ii[e]), int(jj[e])
        for which, J in ((i, Ji), (j, Jj)):
            for k in range(6):
                d = torch.zeros(6, dtype=D)
                d[k] = eps
                plus, minus = poses.clone(), poses.clone()
                plus[which] = lie.retract(poses[which], d)
                minus[which] = lie.retract(poses[which], -d)
                cp, _ = projective.reproject(plus, disps, K, ii[e:e + 1], jj[e:e + 1])
                cm, _ = projective.reproject(minus, disps, K, ii[e:e + 1], jj[e:e + 1])
                num = (cp - cm)[0] / (2 * eps)
                assert torch.allclose(J[e, ..., k], num, atol=1e-6), (e, which, k)
        dp, dm = disps.clone(), disps.clone()
        dp[i] += eps
        dm[i] -= eps
        cp, _ = projective.reproject(poses, dp, K, ii[e:e + 1], jj[e:e + 1])
        cm, _ = projective.reproject(poses, dm, K, ii[e:e + 1], jj[e:e + 1])
        assert torch.allclose(Jz[e], (cp - cm)[0] / (2 * eps), atol=1e-6)
    # a wrong-sign pose Jacobian would be caught: the two are not equal up to sign in general
    assert (Ji + Jj).abs().max() > 1e-3


def test_points_behind_the_camera_are_invalid_and_frame_distance_reports_1000():
    K = torch.tensor([[10.0, 10.0, 4.0, 3.0]], dtype=D).repeat(2, 1)
    disps = torch.ones(2, 6, 8, dtype=D)
    poses = lie.identity((2,), D)
    poses[1, 2] = -2.0          # camera 1 is 2 units behind: z_j = 1 - 2 < 0 for every point
    _, valid = projective.reproject(poses, disps, K, torch.tensor([0]), torch.tensor([1]))
    assert not valid.any()
    d = projective.frame_distance(poses, disps, K, torch.tensor([0]), torch.tensor([1]))
    assert float(d) == 1000.0
    poses[1, 2] = 0.0
    poses[1, 0] = 0.1          # sideways by 0.1 at disparity 1: 1 pixel of flow everywhere
    d = projective.frame_distance(poses, disps, K, torch.tensor([0]), torch.tensor([1]))
    assert math.isclose(float(d), 1.0, rel_tol=1e-9)
