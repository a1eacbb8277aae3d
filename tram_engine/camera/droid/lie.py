"""SE(3) on tensors, batched over any leading axes, in DROID's data layout.

A pose is a (..., 7) tensor [tx, ty, tz, qx, qy, qz, qw] (unit quaternion, scalar last), acting on
points as x -> R x + t. A tangent vector is (..., 6) [tau, phi]: translation part first, rotation
(axis-angle) second. Updates are applied on the left, X <- exp(xi) X, as DROID's BA does.
"""

from __future__ import annotations

import torch

from ...geometry import torch_ops

_SMALL = 1e-4            # below this rotation angle (rad) the closed forms give way to series


def skew(v: torch.Tensor) -> torch.Tensor:
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], dim=-1).reshape(v.shape[:-1] + (3, 3))


def quat_mul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    av, aw = a[..., :3], a[..., 3:]
    bv, bw = b[..., :3], b[..., 3:]
    v = aw * bv + bw * av + torch.cross(av, bv, dim=-1)
    w = aw * bw - (av * bv).sum(-1, keepdim=True)
    return torch.cat([v, w], dim=-1)


def quat_rotate(q: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """R(q) p without building R: p + 2 w (v x p) + 2 v x (v x p)."""
    v, w = q[..., :3], q[..., 3:]
    uv = torch.cross(v, p, dim=-1)
    return p + 2.0 * (w * uv + torch.cross(v, uv, dim=-1))


def quat_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """DROID's [x, y, z, w] order; the engine's conversion takes w first."""
    return torch_ops.quat_to_matrix(q[..., [3, 0, 1, 2]])


def matrix_to_quat(R: torch.Tensor) -> torch.Tensor:
    """Rotation matrices to unit quaternions (xyzw, w >= 0), by the largest-diagonal branch."""
    m = R.reshape(-1, 3, 3)
    tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    cands = torch.stack([
        torch.stack([m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1], 1 + tr], -1),
        torch.stack([1 + m[:, 0, 0] - m[:, 1, 1] - m[:, 2, 2], m[:, 0, 1] + m[:, 1, 0], m[:, 0, 2] + m[:, 2, 0],
                     m[:, 2, 1] - m[:, 1, 2]], -1),
        torch.stack([m[:, 0, 1] + m[:, 1, 0], 1 + m[:, 1, 1] - m[:, 0, 0] - m[:, 2, 2], m[:, 1, 2] + m[:, 2, 1],
                     m[:, 0, 2] - m[:, 2, 0]], -1),
        torch.stack([m[:, 0, 2] + m[:, 2, 0], m[:, 1, 2] + m[:, 2, 1], 1 + m[:, 2, 2] - m[:, 0, 0] - m[:, 1, 1],
                     m[:, 1, 0] - m[:, 0, 1]], -1),
    ], dim=1)
    key = torch.stack([tr, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], -1).argmax(-1)
    q = cands[torch.arange(len(m)), key]
    q = q / q.norm(dim=-1, keepdim=True)
    q = torch.where(q[:, 3:] < 0, -q, q)
    return q.reshape(R.shape[:-2] + (4,))


def identity(shape=(), dtype=torch.float32, device=None) -> torch.Tensor:
    T = torch.zeros(tuple(shape) + (7,), dtype=dtype, device=device)
    T[..., 6] = 1.0
    return T


def from_Rt(R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    return torch.cat([t, matrix_to_quat(R)], dim=-1)


def to_matrix(T: torch.Tensor) -> torch.Tensor:
    """(..., 4, 4) homogeneous matrices."""
    M = torch.zeros(T.shape[:-1] + (4, 4), dtype=T.dtype, device=T.device)
    M[..., :3, :3] = quat_to_matrix(T[..., 3:])
    M[..., :3, 3] = T[..., :3]
    M[..., 3, 3] = 1.0
    return M


def compose(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """a * b: apply b first, then a."""
    q = quat_mul(a[..., 3:], b[..., 3:])
    t = quat_rotate(a[..., 3:], b[..., :3]) + a[..., :3]
    return torch.cat([t, q], dim=-1)


def inverse(T: torch.Tensor) -> torch.Tensor:
    qi = torch.cat([-T[..., 3:6], T[..., 6:]], dim=-1)
    return torch.cat([-quat_rotate(qi, T[..., :3]), qi], dim=-1)


def act(T: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """T applied to 3-D points p (..., 3); T broadcasts against p's leading axes."""
    return quat_rotate(T[..., 3:], p) + T[..., :3]


def _series(theta2: torch.Tensor):
    """sin(t)/t, (1-cos t)/t^2, (t - sin t)/t^3 for theta2 = t^2, accurate in float32 near 0."""
    tiny = theta2 < 1e-8
    t = torch.where(tiny, torch.ones_like(theta2), theta2).sqrt()
    a = torch.where(tiny, 1 - theta2 / 6, torch.sin(t) / t)
    half = torch.sin(0.5 * t) / t
    b = torch.where(tiny, 0.5 - theta2 / 24, 2 * half * half)
    # t - sin t cancels badly below t ~ 0.1: use the series there (next term t^6 / 9!)
    small = theta2 < 1e-2
    c = torch.where(small, 1.0 / 6 - theta2 / 120 + theta2 * theta2 / 5040, (t - torch.sin(t)) / (theta2 * t))
    return a, b, c


def so3_exp(phi: torch.Tensor) -> torch.Tensor:
    """Axis-angle to quaternion (xyzw)."""
    theta2 = (phi * phi).sum(-1, keepdim=True)
    small = theta2 < _SMALL ** 2
    t = torch.where(small, torch.ones_like(theta2), theta2).sqrt()
    half = torch.where(small, 0.5 - theta2 / 48, torch.sin(0.5 * t) / t)
    w = torch.where(small, 1 - theta2 / 8, torch.cos(0.5 * t))
    return torch.cat([half * phi, w], dim=-1)


def so3_log(q: torch.Tensor) -> torch.Tensor:
    """Quaternion to axis-angle with angle in [0, pi] (q and -q give the same rotation)."""
    q = torch.where(q[..., 3:] < 0, -q, q)
    v, w = q[..., :3], q[..., 3:]
    n = v.norm(dim=-1, keepdim=True)
    small = n < _SMALL
    safe_n = torch.where(small, torch.ones_like(n), n)
    # 2 atan2(n, w) / n, and its expansion 2/w (1 - n^2 / (3 w^2)) near the identity
    k = torch.where(small, 2.0 / w * (1 - n * n / (3 * w * w)), 2.0 * torch.atan2(n, w) / safe_n)
    return k * v


def left_jacobian_so3(phi: torch.Tensor) -> torch.Tensor:
    """V(phi) = I + b [phi]x + c [phi]x^2: maps tau to the translation of exp([tau, phi])."""
    theta2 = (phi * phi).sum(-1, keepdim=True).unsqueeze(-1)
    _, b, c = _series(theta2)
    K = skew(phi)
    eye = torch.eye(3, dtype=phi.dtype, device=phi.device).expand_as(K)
    return eye + b * K + c * (K @ K)


def exp(xi: torch.Tensor) -> torch.Tensor:
    tau, phi = xi[..., :3], xi[..., 3:]
    t = (left_jacobian_so3(phi) @ tau.unsqueeze(-1)).squeeze(-1)
    return torch.cat([t, so3_exp(phi)], dim=-1)


def log(T: torch.Tensor) -> torch.Tensor:
    phi = so3_log(T[..., 3:])
    V = left_jacobian_so3(phi)
    tau = torch.linalg.solve(V, T[..., :3].unsqueeze(-1)).squeeze(-1)
    return torch.cat([tau, phi], dim=-1)


def adjoint_matrix(T: torch.Tensor) -> torch.Tensor:
    """(..., 6, 6) Ad_T with T exp(xi) T^-1 = exp(Ad_T xi): [[R, [t]x R], [0, R]]."""
    R = quat_to_matrix(T[..., 3:])
    A = torch.zeros(T.shape[:-1] + (6, 6), dtype=T.dtype, device=T.device)
    A[..., :3, :3] = R
    A[..., :3, 3:] = skew(T[..., :3]) @ R
    A[..., 3:, 3:] = R
    return A


def adjoint(T: torch.Tensor, xi: torch.Tensor) -> torch.Tensor:
    phi = quat_rotate(T[..., 3:], xi[..., 3:])
    tau = quat_rotate(T[..., 3:], xi[..., :3]) + torch.cross(T[..., :3], phi, dim=-1)
    return torch.cat([tau, phi], dim=-1)


def retract(T: torch.Tensor, xi: torch.Tensor) -> torch.Tensor:
    """exp(xi) * T, the BA update."""
    return compose(exp(xi), T)


def normalize(T: torch.Tensor) -> torch.Tensor:
    q = T[..., 3:] / T[..., 3:].norm(dim=-1, keepdim=True)
    return torch.cat([T[..., :3], q], dim=-1)


def interpolate(a: torch.Tensor, b: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """exp(s log(b a^-1)) a: the pose a fraction s of the way from a to b (DROID's filler start)."""
    return compose(exp(s.unsqueeze(-1) * log(compose(b, inverse(a)))), a)
