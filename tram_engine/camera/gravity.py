"""Gravity and floor: express a camera estimate in the contract's world (+Z up, floor at z = 0).

The floor is the largest plane of scene points whose normal is near the cameras' average "down"
(handheld cameras are held roughly upright) and that lies below the cameras. Yaw and origin: the
first camera stands above the origin and looks along +Y.
"""

from __future__ import annotations

import numpy as np

from ..conventions import A_FIRST_CAMERA
from .base import CameraEstimate

MAX_TILT_DEG = 35.0


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation taking unit vector a onto unit vector b."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    if c < -1 + 1e-9:
        axis = np.cross(a, [1.0, 0, 0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0, 1.0, 0])
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + k + k @ k / (1 + c)


def fit_floor(points: np.ndarray, cam_centres: np.ndarray, down: np.ndarray, rng=None, iterations: int = 400):
    """RANSAC plane (normal n pointing up, offset d: n.x + d = 0) or None."""
    if points is None or len(points) < 30:
        return None
    rng = rng or np.random.default_rng(0)
    spread = np.median(np.linalg.norm(points - np.median(points, axis=0), axis=1))
    threshold = 0.01 * max(spread, 1e-9)
    up0 = -down / np.linalg.norm(down)
    best, best_count = None, 0
    cos_max = np.cos(np.radians(MAX_TILT_DEG))
    for _ in range(iterations):
        sample = points[rng.choice(len(points), 3, replace=False)]
        n = np.cross(sample[1] - sample[0], sample[2] - sample[0])
        norm = np.linalg.norm(n)
        if norm < 1e-12:
            continue
        n /= norm
        if np.dot(n, up0) < 0:
            n = -n
        if np.dot(n, up0) < cos_max:
            continue
        d = -np.dot(n, sample[0])
        if np.median(cam_centres @ n + d) <= 0:   # the floor is below the cameras
            continue
        count = int(np.count_nonzero(np.abs(points @ n + d) < threshold))
        if count > best_count:
            best, best_count = (n, d), count
    if best is None or best_count < max(20, 0.03 * len(points)):
        return None
    n, d = best
    inl = points[np.abs(points @ n + d) < threshold]
    centre = inl.mean(axis=0)
    _, _, vt = np.linalg.svd(inl - centre)
    n_ref = vt[-1] if np.dot(vt[-1], n) > 0 else -vt[-1]
    return n_ref, -float(np.dot(n_ref, centre)), best_count


def align_to_gravity(est: CameraEstimate) -> None:
    """In place: rotate/translate (no scaling) the estimate into +Z up with the floor at z = 0."""
    if est.static:
        est.apply_similarity(A_FIRST_CAMERA, np.zeros(3), 1.0)
        est.warnings.append("static camera: no gravity estimate; the camera is assumed level at the origin")
        return
    down = est.R[:, :, 1].mean(axis=0)            # camera +y (image down) in the world, averaged
    floor = fit_floor(est.points, est.t, down)
    if floor is not None:
        up, d, count = floor
        est.stats["floor_points"] = count
    else:
        up, d = -down / np.linalg.norm(down), None
        est.warnings.append("no floor plane found in the scene points: up is the cameras' average up, "
                            "and the floor is placed through the lowest scene points")
    R_up = rotation_between(up, np.array([0.0, 0.0, 1.0]))
    # Yaw: first camera's viewing direction, on the floor, along +Y.
    fwd = R_up @ est.R[0][:, 2]
    heading = np.arctan2(fwd[0], fwd[1])
    c, s = np.cos(heading), np.sin(heading)
    R_yaw = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    R = R_yaw @ R_up
    centre0 = R @ est.t[0]
    if d is not None:
        floor_z = -d                               # n.x + d = 0 with n -> +Z
    else:
        pts_z = (est.points @ R.T)[:, 2] if est.points is not None and len(est.points) else (est.t @ R.T)[:, 2]
        floor_z = float(np.percentile(pts_z, 2))
    t = -np.array([centre0[0], centre0[1], floor_z])
    est.apply_similarity(R, t, 1.0)
    est.gravity_aligned = floor is not None
