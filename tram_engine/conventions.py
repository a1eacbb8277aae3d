"""Coordinate conventions, written once.

World (the result file, the Blender scene): right-handed, metres, +Z up (gravity along -Z),
floor at z = 0.

Camera axes in the result file: OpenCV (x right, y down, z forward). A camera pose is
camera-to-world: a point X_c in camera t maps to X_w = R[t] @ X_c + C[t], where C[t] is the
camera centre in the world.

TRAM's gravity-aligned world is y-up: X_ours = A_YUP @ X_tram with A_YUP = Rx(+90 deg),
(x, y, z) -> (x, -z, y). TRAM's raw SLAM world (first camera, OpenCV axes, y down) becomes ours
with A_FIRST_CAMERA = Rx(-90 deg), (x, y, z) -> (x, z, -y): the first camera then looks along +Y.

A Blender camera looks down its local -Z with +Y up: its world rotation is
R_blender = R_opencv @ diag(1, -1, -1).

SMPL's canonical body frame is Y up, facing +Z; a global orientation in the result file maps
that frame into our world, so a standing person has a global orientation of about Rx(+90 deg).
"""

from __future__ import annotations

import numpy as np

A_YUP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
A_FIRST_CAMERA = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
OPENCV_TO_BLENDER_CAMERA = np.diag([1.0, -1.0, -1.0])
UP = np.array([0.0, 0.0, 1.0])


def opencv_to_blender_camera_rotation(R_wc: np.ndarray) -> np.ndarray:
    """Camera-to-world rotation with OpenCV axes -> the Blender camera object's world rotation."""
    return np.asarray(R_wc, dtype=np.float64) @ OPENCV_TO_BLENDER_CAMERA


def world_to_camera(points_world: np.ndarray, R_wc: np.ndarray, C: np.ndarray) -> np.ndarray:
    """World points (...,N,3) in the camera's OpenCV axes, for camera-to-world poses (R_wc, C)."""
    return np.einsum("...ji,...nj->...ni", R_wc, points_world - C[..., None, :])


def intrinsics_per_frame(intrinsics, focal_scale=None, rows=None) -> np.ndarray:
    """(M,4) fx, fy, cx, cy of each frame: `intrinsics` (4,) with the focal times `focal_scale` (F,)
    (a zoom; None: a fixed lens), for the camera rows `rows` (default all; with no focal_scale, rows
    must be given)."""
    K = np.asarray(intrinsics, dtype=np.float64)
    scale = np.ones(len(rows)) if focal_scale is None else np.asarray(focal_scale, dtype=np.float64)
    if focal_scale is not None and rows is not None:
        scale = scale[np.asarray(rows)]
    out = np.tile(K, (len(scale), 1))
    out[:, :2] *= scale[:, None]
    return out


def _pinhole(intrinsics) -> tuple:
    """fx, fy, cx, cy of (4,) intrinsics, or of (M,4) ones shaped (M,1) to broadcast over M frames' points."""
    K = np.asarray(intrinsics, dtype=np.float64)
    return tuple(K[..., i, None] if K.ndim == 2 else K[i] for i in range(4))


def project_points(points_world: np.ndarray, R_wc: np.ndarray, C: np.ndarray,
                   intrinsics: np.ndarray) -> np.ndarray:
    """Pinhole projection (OpenCV axes) of world points (...,N,3) to pixels (...,N,2). intrinsics (4,),
    or (M,4) per frame for points (M,N,3)."""
    fx, fy, cx, cy = _pinhole(intrinsics)
    Xc = world_to_camera(points_world, R_wc, C)
    z = Xc[..., 2]
    return np.stack([fx * Xc[..., 0] / z + cx, fy * Xc[..., 1] / z + cy], axis=-1)


def in_picture(points_cam: np.ndarray, intrinsics, width: int, height: int, margin: float = 0.0) -> np.ndarray:
    """(...,N) bool: camera-frame points in front of the camera that project inside the picture,
    less `margin` (a share of the width and height) at every edge. intrinsics (4,) or (M,4) as in
    project_points."""
    fx, fy, cx, cy = _pinhole(intrinsics)
    z = points_cam[..., 2]
    safe = np.maximum(z, 1e-6)
    u, v = fx * points_cam[..., 0] / safe + cx, fy * points_cam[..., 1] / safe + cy
    return ((z > 0) & (u >= margin * width) & (u <= (1 - margin) * width)
            & (v >= margin * height) & (v <= (1 - margin) * height))
