"""SE(3) / Sim(3) helpers and Umeyama alignment (numpy)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def se3_matrix(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(...,3,3), (...,3) -> (...,4,4)."""
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    T = np.zeros(R.shape[:-2] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def se3_inverse(T: np.ndarray) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Rt = np.swapaxes(R, -1, -2)
    return se3_matrix(Rt, -np.einsum("...ij,...j->...i", Rt, t))


def apply_transform(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to points (...,3)."""
    T = np.asarray(T, dtype=np.float64)
    return points @ T[:3, :3].T + T[:3, 3]


@dataclass(frozen=True)
class Sim3:
    """x -> s * R @ x + t."""

    R: np.ndarray
    t: np.ndarray
    s: float = 1.0

    def apply(self, points: np.ndarray) -> np.ndarray:
        return self.s * (np.asarray(points, dtype=np.float64) @ self.R.T) + self.t

    def matrix(self) -> np.ndarray:
        T = se3_matrix(self.R * self.s, self.t)
        return T

    def inverse(self) -> "Sim3":
        Rt = self.R.T
        return Sim3(Rt, -(Rt @ self.t) / self.s, 1.0 / self.s)


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = True) -> Sim3:
    """Least-squares similarity (or rigid) transform mapping src (N,3) onto dst (N,3).

    Umeyama (1991): minimises sum |dst_i - (s R src_i + t)|^2.
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[0] < 1:
        raise ValueError(f"umeyama needs two (N,d) arrays of the same shape, got {src.shape} and {dst.shape}")
    n, d = src.shape
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.T @ xs / n
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(d)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[-1, -1] = -1.0
    R = U @ S @ Vt
    if with_scale:
        var_s = (xs * xs).sum() / n
        s = float(np.trace(np.diag(D) @ S) / var_s) if var_s > 0 else 1.0
    else:
        s = 1.0
    t = mu_d - s * R @ mu_s
    return Sim3(R, t, s)
