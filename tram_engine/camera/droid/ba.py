"""Dense bundle adjustment over keyframe poses and per-pixel inverse depths (DROID's solver in torch).

Each edge (i, j) asks that every pixel of keyframe i, reprojected into keyframe j with its inverse
depth, lands on the target coordinates the update operator predicted, weighted per pixel and axis.
Gauss-Newton: the inverse depths only couple to the poses of their own source keyframe's edges, so
their block is diagonal and is eliminated by the Schur complement; the reduced pose system is
damped as DROID damps it (diagonal += ep + lm * diagonal) and solved by Cholesky. Depth damping is
0.2 * eta + 1e-7 with eta from the network. Poses outside [t0, t1) stay fixed.
"""

from __future__ import annotations

import torch

from . import lie
from .projective import BA_MIN_DEPTH, reproject

WEIGHT_SCALE = 1e-3      # DROID's kernel scales the network confidences by this
MIN_DISP = 1e-3          # disparity clamp, once after all iterations (depth_video.py ba())
DEPTH_DAMPING = 0.2
DEPTH_EPS = 1e-7


def _normal_equations(poses, disps, K, targets, weights, ii, jj):
    coords, valid, Ji, Jj, Jz = reproject(poses, disps, K, ii, jj, jacobians=True, min_depth=BA_MIN_DEPTH)
    r = targets - coords
    # points behind the camera (or overflowing ones, from a bad start) contribute nothing
    valid = valid & torch.isfinite(r).all(-1) & torch.isfinite(Ji).all((-2, -1)) & torch.isfinite(Jj).all((-2, -1)) \
        & torch.isfinite(Jz).all(-1)
    keep = valid[..., None]
    r = torch.where(keep, r, 0.0)
    Ji = torch.where(keep[..., None], Ji, 0.0)
    Jj = torch.where(keep[..., None], Jj, 0.0)
    Jz = torch.where(keep, Jz, 0.0)
    w = WEIGHT_SCALE * weights * keep.to(weights.dtype)
    E = len(ii)
    wJi = w[..., None] * Ji
    wJj = w[..., None] * Jj
    flat = (E, -1, 2)
    Ji_f, Jj_f = Ji.reshape(flat + (6,)), Jj.reshape(flat + (6,))
    wJi_f, wJj_f = wJi.reshape(flat + (6,)), wJj.reshape(flat + (6,))
    r_f = r.reshape(flat)
    blocks = {
        "ii": torch.einsum("epka,epkb->eab", wJi_f, Ji_f),
        "ij": torch.einsum("epka,epkb->eab", wJi_f, Jj_f),
        "jj": torch.einsum("epka,epkb->eab", wJj_f, Jj_f),
    }
    vi = torch.einsum("epka,epk->ea", wJi_f, r_f)
    vj = torch.einsum("epka,epk->ea", wJj_f, r_f)
    Jz_f = Jz.reshape(flat)
    # pose-depth coupling per pixel: (E, hw, 12) for [pose i | pose j]
    G = torch.cat([torch.einsum("epka,epk->epa", wJi_f, Jz_f), torch.einsum("epka,epk->epa", wJj_f, Jz_f)], -1)
    wJz = w.reshape(flat) * Jz_f
    Cz = (wJz * Jz_f).sum(-1)          # (E, hw)
    wz = (wJz * r_f).sum(-1)
    return blocks, vi, vj, G, Cz, wz, r, w


def bundle_adjust(poses: torch.Tensor, disps: torch.Tensor, K: torch.Tensor, targets: torch.Tensor,
                  weights: torch.Tensor, eta: torch.Tensor | None, ii: torch.Tensor, jj: torch.Tensor,
                  t0: int = 1, t1: int | None = None, iters: int = 2, lm: float = 1e-4, ep: float = 0.1,
                  motion_only: bool = False):
    """Gauss-Newton steps in place on `poses` (N, 7) and `disps` (N, h, w); returns them.

    K (N, 4) at the disparity resolution; targets (E, h, w, 2) coordinates in frame jj of the pixels
    of frame ii; weights (E, h, w, 2) >= 0; eta (N, h, w) depth damping of each source keyframe.
    `motion_only` keeps the depths and solves for the poses alone (DROID's trajectory filler).
    As DROID, the disparities are clamped at MIN_DISP once, after the last iteration."""
    N = disps.shape[0]
    t1 = N if t1 is None else t1
    if t1 - t0 <= 0:
        return poses, disps.clamp(min=MIN_DISP)
    if eta is None:
        eta = torch.zeros_like(disps)
    for _ in range(iters):
        poses, disps = gauss_newton_step(poses, disps, K, targets, weights, eta, ii, jj, t0, t1, lm, ep, motion_only)
    return poses, disps.clamp(min=MIN_DISP)


def gauss_newton_step(poses, disps, K, targets, weights, eta, ii, jj, t0: int, t1: int, lm: float, ep: float,
                      motion_only: bool = False):
    """One unclamped step of DROID's ba kernel (droid_kernels.cu ba_cuda)."""
    N, h, w = disps.shape
    n = t1 - t0
    dev, dt = poses.device, poses.dtype
    acc = torch.float32 if dev.type == "mps" else torch.float64    # the reduced system; MPS has no float64
    var_i, var_j = ii - t0, jj - t0
    free_i = (var_i >= 0) & (var_i < n)
    free_j = (var_j >= 0) & (var_j < n)
    sources = torch.unique(ii)
    blocks, vi, vj, G, Cz, wz, _, _ = _normal_equations(poses, disps, K, targets, weights, ii, jj)
    S = torch.zeros(n + 1, n + 1, 6, 6, dtype=acc, device=dev)
    y = torch.zeros(n + 1, 6, dtype=acc, device=dev)
    # fixed poses go to the spare slot n, which is dropped before solving
    a = torch.where(free_i, var_i, n)
    b = torch.where(free_j, var_j, n)
    S.index_put_((a, a), blocks["ii"].to(acc), accumulate=True)
    S.index_put_((a, b), blocks["ij"].to(acc), accumulate=True)
    S.index_put_((b, a), blocks["ij"].transpose(1, 2).to(acc), accumulate=True)
    S.index_put_((b, b), blocks["jj"].to(acc), accumulate=True)
    y.index_add_(0, a, vi.to(acc))
    y.index_add_(0, b, vj.to(acc))
    C = torch.zeros(N, h * w, dtype=dt, device=dev).index_add_(0, ii, Cz)
    wzk = torch.zeros(N, h * w, dtype=dt, device=dev).index_add_(0, ii, wz)
    Q = 1.0 / (C + DEPTH_DAMPING * eta.reshape(N, -1) + DEPTH_EPS)
    S = S.permute(0, 2, 1, 3).reshape(6 * (n + 1), 6 * (n + 1))
    y = y.reshape(-1)
    idx = torch.stack([a, b], 1)                       # (E, 2) pose slots of [i | j]
    if not motion_only:
        for k in sources.tolist():
            edges = torch.nonzero(ii == k).squeeze(1)
            Gk = G[edges].permute(0, 2, 1).reshape(-1, h * w)          # (m*12, hw)
            GQ = Gk * Q[k]
            slots = (idx[edges][:, :, None] * 6 + torch.arange(6, device=dev)).reshape(-1)
            S.index_put_((slots[:, None], slots[None, :]), -(GQ @ Gk.T).to(acc), accumulate=True)
            y.index_put_((slots,), -(GQ @ wzk[k]).to(acc), accumulate=True)
    dx = _damped_solve(S[: 6 * n, : 6 * n], y[: 6 * n], lm, ep)
    dx_full = torch.cat([dx.to(dt).reshape(n, 6), torch.zeros(1, 6, dtype=dt, device=dev)])
    if not motion_only:
        # back-substitution: dz = Q (wz - G^T dx), summed over the source's edges; DROID's EvT6x1
        # kernel skips pose index 0 (`idx <= 0`), so the first free pose's step is left out
        dx_back = dx_full.clone()
        dx_back[0] = 0.0
        Gdx = (G * dx_back[idx].reshape(len(ii), 1, 12)).sum(-1)
        rhs = wzk - torch.zeros_like(wzk).index_add_(0, ii, Gdx)
        dz = (Q * rhs).reshape(N, h, w)
        upd = torch.zeros(N, dtype=torch.bool, device=dev)
        upd[sources] = True
        new = disps + dz
        disps = torch.where(upd[:, None, None] & torch.isfinite(new), new, disps)
    poses = poses.clone()
    moved = lie.normalize(lie.retract(poses[t0:t1], dx_full[:n]))
    # a step that overflows (possible from a wild start, e.g. an untrained network) is not taken
    poses[t0:t1] = torch.where(torch.isfinite(moved).all(-1, keepdim=True), moved, poses[t0:t1])
    return poses, disps


def _damped_solve(S: torch.Tensor, y: torch.Tensor, lm: float, ep: float) -> torch.Tensor:
    """Cholesky of the damped system (diagonal += ep + lm * diagonal); no step at all when it is not
    positive definite, as DROID's SimplicialLLT solve, or not finite."""
    if not (torch.isfinite(S).all() and torch.isfinite(y).all()):
        return torch.zeros_like(y)
    L, info = torch.linalg.cholesky_ex(S + torch.diag(ep + lm * torch.diagonal(S)))
    if int(info) != 0:
        return torch.zeros_like(y)
    return torch.cholesky_solve(y[:, None], L)[:, 0]

