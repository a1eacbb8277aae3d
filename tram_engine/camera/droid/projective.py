"""Pinhole projection with inverse depth, the flow one pose pair induces, and its Jacobians.

A source pixel (u, v) with inverse depth d is the homogeneous point P = (x, y, 1, d),
x = (u - cx) / fx, y = (v - cy) / fy. The relative pose T_ij = G_j G_i^-1 (world-to-camera poses G)
maps it to (R [x y 1] + d t, d), which projects to fx X / Z + cx, fy Y / Z + cy. Everything here
runs at DROID's 1/8 resolution with intrinsics divided by 8, and is batched over edges.
"""

from __future__ import annotations

import torch

from . import lie

MIN_DEPTH = 0.2     # homogeneous z (target depth / source depth) below which a point does not count
BA_MIN_DEPTH = 0.25  # the same cut in DROID's CUDA BA and frame-distance kernels
NEAR_Z = 0.1         # DROID's proj(): a point with z below this is projected as if z were 1


def pixel_grid(h: int, w: int, dtype=torch.float32, device=None) -> torch.Tensor:
    """(h, w, 2) pixel coordinates (u, v), pixel centres at integers."""
    v, u = torch.meshgrid(torch.arange(h, dtype=dtype, device=device),
                          torch.arange(w, dtype=dtype, device=device), indexing="ij")
    return torch.stack([u, v], dim=-1)


def unproject(disps: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """disps (..., h, w), K (..., 4) -> homogeneous points (..., h, w, 4)."""
    h, w = disps.shape[-2:]
    uv = pixel_grid(h, w, disps.dtype, disps.device)
    fx, fy, cx, cy = (K[..., i, None, None] for i in range(4))
    x = (uv[..., 0] - cx) / fx
    y = (uv[..., 1] - cy) / fy
    return torch.stack([x, y, torch.ones_like(disps), disps], dim=-1)


def transform(T: torch.Tensor, P: torch.Tensor) -> torch.Tensor:
    """T (..., 7) on homogeneous points P (..., h, w, 4)."""
    Tb = T[..., None, None, :]
    xyz = lie.quat_rotate(Tb[..., 3:], P[..., :3]) + Tb[..., :3] * P[..., 3:]
    return torch.cat([xyz, P[..., 3:]], dim=-1)


def project(P: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Pinhole projection as DROID's geom/projective_ops.py proj(): z < 0.1 (near or behind the
    camera) is replaced by 1, and those coordinates go on to the motion features and lookups."""
    fx, fy, cx, cy = (K[..., i, None, None] for i in range(4))
    Z = P[..., 2]
    Z = torch.where(Z < NEAR_Z, torch.ones_like(Z), Z)
    return torch.stack([fx * P[..., 0] / Z + cx, fy * P[..., 1] / Z + cy], dim=-1)


def relative(poses: torch.Tensor, ii: torch.Tensor, jj: torch.Tensor) -> torch.Tensor:
    """T_ij = G_j G_i^-1 for each edge."""
    return lie.compose(poses[jj], lie.inverse(poses[ii]))


def reproject(poses, disps, K, ii, jj, jacobians: bool = False, min_depth: float = MIN_DEPTH):
    """Coordinates in frame j of every pixel of frame i, per edge: (E, h, w, 2), valid (E, h, w).

    With `jacobians`, also Ji, Jj (E, h, w, 2, 6) w.r.t. left updates exp(xi) G of the two poses and
    Jz (E, h, w, 2) w.r.t. the source inverse depth."""
    Kx = K[ii]
    P_i = unproject(disps[ii], Kx)
    T_ij = relative(poses, ii, jj)
    P_j = transform(T_ij, P_i)
    coords = project(P_j, K[jj])
    valid = (P_j[..., 2] > min_depth)
    if not jacobians:
        return coords, valid
    Kj = K[jj]
    fx, fy = Kj[:, 0, None, None], Kj[:, 1, None, None]
    X, Y, Z, W = P_j.unbind(-1)
    Z = Z.clamp(min=0.1 * MIN_DEPTH)
    o = torch.zeros_like(X)
    # d(pixel)/d(X, Y, Z): (E, h, w, 2, 3)
    dpi = torch.stack([fx / Z, o, -fx * X / (Z * Z), o, fy / Z, -fy * Y / (Z * Z)], dim=-1)
    dpi = dpi.reshape(X.shape + (2, 3))
    # d(X, Y, Z)/d(xi) for exp(xi) P: [W I, -[P]x]
    dP = torch.cat([W[..., None, None] * torch.eye(3, dtype=X.dtype, device=X.device).expand(X.shape + (3, 3)),
                    -lie.skew(P_j[..., :3])], dim=-1)
    Jj = dpi @ dP
    Ad = lie.adjoint_matrix(T_ij)[:, None, None]
    Ji = -(Jj @ Ad)
    t = T_ij[:, None, None, :3, None]
    Jz = (dpi @ t).squeeze(-1)
    return coords, valid, Ji, Jj, Jz


def induced_flow(poses, disps, K, ii, jj):
    coords, valid = reproject(poses, disps, K, ii, jj)
    h, w = disps.shape[-2:]
    return coords - pixel_grid(h, w, disps.dtype, disps.device), valid


def frame_distance(poses, disps, K, ii, jj, beta: float = 0.3) -> torch.Tensor:
    """DROID's frame_distance kernel, one direction: per pixel, the induced flow of the full motion
    (weight beta) and of the translation alone (1 - beta), each counted only where its own
    transformed z exceeds 0.25; the weighted sum over the weight of the counted pixels, or 1000 when
    that weight is under 75 % of the total."""
    h, w = disps.shape[-2:]
    grid = pixel_grid(h, w, disps.dtype, disps.device)
    T_ij = relative(poses, ii, jj)
    t_only = torch.cat([T_ij[..., :3], lie.identity(T_ij.shape[:-1], T_ij.dtype, T_ij.device)[..., 3:]], dim=-1)
    P_i = unproject(disps[ii], K[ii])
    accum = valid = 0.0
    for T, weight in ((T_ij, beta), (t_only, 1.0 - beta)):
        P_j = transform(T, P_i)
        Z = P_j[..., 2]
        ok = Z > BA_MIN_DEPTH
        Zs = torch.where(ok, Z, torch.ones_like(Z))          # uncounted pixels: any finite value
        uv = torch.stack([K[jj][:, 0, None, None] * P_j[..., 0] / Zs + K[jj][:, 2, None, None],
                          K[jj][:, 1, None, None] * P_j[..., 1] / Zs + K[jj][:, 3, None, None]], dim=-1)
        flow = (uv - grid).norm(dim=-1)
        accum = accum + weight * torch.where(ok, flow, torch.zeros_like(flow)).sum((-2, -1))
        valid = valid + weight * ok.to(flow.dtype).sum((-2, -1))
    total = float(h * w)          # beta + (1 - beta) per pixel
    mean = accum / torch.where(valid > 0, valid, torch.ones_like(valid))
    return torch.where(valid / (total + 1e-8) < 0.75, torch.full_like(mean, 1000.0), mean)
