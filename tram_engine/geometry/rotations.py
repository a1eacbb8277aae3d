"""Rotation conversions in numpy, batched over leading axes.

Quaternions are (w, x, y, z), unit length. Axis-angle is a 3-vector whose norm is the angle
in radians. The 6D representation follows HMR2 / TRAM: two 3-vectors a1 = x[..., 0:3] and
a2 = x[..., 3:6] are Gram-Schmidt orthonormalised into the first two columns of R.
"""

from __future__ import annotations

import numpy as np

_EPS = 1e-12


def _skew(v: np.ndarray) -> np.ndarray:
    out = np.zeros(v.shape[:-1] + (3, 3), dtype=v.dtype)
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def axis_angle_to_matrix(aa: np.ndarray) -> np.ndarray:
    """Rodrigues' formula; exact near zero through the Taylor series of sin(t)/t and (1-cos t)/t^2."""
    aa = np.asarray(aa, dtype=np.float64)
    theta = np.linalg.norm(aa, axis=-1, keepdims=True)[..., None]  # (...,1,1)
    t2 = theta * theta
    small = theta < 1e-4
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - t2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - t2 / 24.0, (1.0 - np.cos(safe)) / (safe * safe))
    k = _skew(aa)
    return np.eye(3) + a * k + b * (k @ k)


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrix to unit quaternion (w, x, y, z) with w >= 0, stable for all angles."""
    R = np.asarray(R, dtype=np.float64)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    # Four candidate magnitudes; pick the largest to avoid dividing by a small number.
    cand = np.stack([
        1.0 + m00 + m11 + m22,
        1.0 + m00 - m11 - m22,
        1.0 - m00 + m11 - m22,
        1.0 - m00 - m11 + m22,
    ], axis=-1)
    best = np.argmax(cand, axis=-1)
    s = np.sqrt(np.maximum(np.take_along_axis(cand, best[..., None], -1)[..., 0], _EPS)) * 2.0
    q = np.empty(R.shape[:-2] + (4,), dtype=np.float64)
    r21_12, r02_20, r10_01 = R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]
    r01_10, r02p20, r12p21 = R[..., 0, 1] + R[..., 1, 0], R[..., 0, 2] + R[..., 2, 0], R[..., 1, 2] + R[..., 2, 1]
    options = [
        np.stack([0.25 * s, r21_12 / s, r02_20 / s, r10_01 / s], -1),
        np.stack([r21_12 / s, 0.25 * s, r01_10 / s, r02p20 / s], -1),
        np.stack([r02_20 / s, r01_10 / s, 0.25 * s, r12p21 / s], -1),
        np.stack([r10_01 / s, r02p20 / s, r12p21 / s, 0.25 * s], -1),
    ]
    for i, opt in enumerate(options):
        sel = best == i
        q[sel] = opt[sel]
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty(q.shape[:-1] + (3, 3), dtype=np.float64)
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - w * z)
    R[..., 0, 2] = 2 * (x * z + w * y)
    R[..., 1, 0] = 2 * (x * y + w * z)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - w * x)
    R[..., 2, 0] = 2 * (x * z - w * y)
    R[..., 2, 1] = 2 * (y * z + w * x)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def matrix_to_axis_angle(R: np.ndarray) -> np.ndarray:
    """Through the quaternion, which keeps angles near pi well conditioned."""
    q = matrix_to_quat(R)
    vec = q[..., 1:]
    sin_half = np.linalg.norm(vec, axis=-1, keepdims=True)
    half = np.arctan2(sin_half, q[..., :1])
    small = sin_half < 1e-8
    # angle/sin(angle/2) -> 2 as the angle goes to 0
    factor = np.where(small, 2.0, 2.0 * half / np.where(small, 1.0, sin_half))
    return vec * factor


def quat_continuous(q: np.ndarray, axis: int = 0) -> np.ndarray:
    """Flip signs along `axis` so that consecutive quaternions lie on one hemisphere.

    Blender interpolates quaternion channels one by one; a q / -q jump between keys would pass
    through a near-zero quaternion and make the bone flip during playback.
    """
    q = np.moveaxis(np.array(q, dtype=np.float64, copy=True), axis, 0)
    for i in range(1, q.shape[0]):
        dot = np.sum(q[i] * q[i - 1], axis=-1, keepdims=True)
        q[i] = np.where(dot < 0, -q[i], q[i])
    return np.moveaxis(q, 0, axis)


def rot6d_to_matrix(x: np.ndarray) -> np.ndarray:
    """HMR2 / TRAM 6D: a1 = x[0:3], a2 = x[3:6]; R = [b1 b2 b3] as columns."""
    x = np.asarray(x, dtype=np.float64)
    a1, a2 = x[..., 0:3], x[..., 3:6]
    b1 = a1 / np.maximum(np.linalg.norm(a1, axis=-1, keepdims=True), _EPS)
    b2 = a2 - np.sum(b1 * a2, axis=-1, keepdims=True) * b1
    b2 = b2 / np.maximum(np.linalg.norm(b2, axis=-1, keepdims=True), _EPS)
    b3 = np.cross(b1, b2)
    return np.stack([b1, b2, b3], axis=-1)


def matrix_to_rot6d(R: np.ndarray) -> np.ndarray:
    """Inverse of rot6d_to_matrix for rotation matrices: the first two columns, concatenated."""
    R = np.asarray(R, dtype=np.float64)
    return np.concatenate([R[..., :, 0], R[..., :, 1]], axis=-1)


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """Geodesic angle of a rotation matrix in radians."""
    R = np.asarray(R, dtype=np.float64)
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(c, -1.0, 1.0))


def orthonormalize(R: np.ndarray) -> np.ndarray:
    """Nearest rotation matrix (SVD, determinant +1)."""
    U, _, Vt = np.linalg.svd(np.asarray(R, dtype=np.float64))
    d = np.sign(np.linalg.det(U @ Vt))
    U[..., :, -1] *= d[..., None]
    return U @ Vt


def rx(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=np.float64)


def ry(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=np.float64)


def rz(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=np.float64)
