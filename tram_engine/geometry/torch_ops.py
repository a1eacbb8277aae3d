"""Torch twins of the numpy rotation functions, for the network code (batched, differentiable).

Importing this module imports torch; the numpy modules beside it do not.
"""

from __future__ import annotations

import torch


def rot6d_to_matrix(x: torch.Tensor) -> torch.Tensor:
    """HMR2 / TRAM 6D (a1 = x[...,0:3], a2 = x[...,3:6]) to rotation matrices with columns b1, b2, b3."""
    a1, a2 = x[..., 0:3], x[..., 3:6]
    b1 = torch.nn.functional.normalize(a1, dim=-1)
    b2 = torch.nn.functional.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1)
    b3 = torch.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def matrix_to_rot6d(R: torch.Tensor) -> torch.Tensor:
    return torch.cat([R[..., :, 0], R[..., :, 1]], dim=-1)


def axis_angle_to_matrix(aa: torch.Tensor) -> torch.Tensor:
    theta = aa.norm(dim=-1, keepdim=True).unsqueeze(-1)
    small = theta < 1e-4
    safe = torch.where(small, torch.ones_like(theta), theta)
    a = torch.where(small, 1.0 - theta * theta / 6.0, torch.sin(safe) / safe)
    b = torch.where(small, 0.5 - theta * theta / 24.0, (1.0 - torch.cos(safe)) / (safe * safe))
    zero = torch.zeros_like(aa[..., 0])
    k = torch.stack([
        zero, -aa[..., 2], aa[..., 1],
        aa[..., 2], zero, -aa[..., 0],
        -aa[..., 1], aa[..., 0], zero,
    ], dim=-1).reshape(aa.shape[:-1] + (3, 3))
    eye = torch.eye(3, dtype=aa.dtype, device=aa.device).expand_as(k)
    return eye + a * k + b * (k @ k)


def quat_to_matrix(q: torch.Tensor) -> torch.Tensor:
    q = torch.nn.functional.normalize(q, dim=-1)
    w, x, y, z = q.unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], dim=-1).reshape(q.shape[:-1] + (3, 3))
