"""The numbers behind the Blender scene, in plain numpy (testable without bpy).

Armature space is the world (the armature object sits at the identity), with the rest skeleton
turned from SMPL's Y-up canonical frame to Blender's Z-up: J' = A @ J, A = Rx(+90 deg).
A rest bone j has rotation B_j (armature space). With G_j the joint's world rotation from the
result file (SMPL canonical -> world), its armature-space local rotation is
  L'_0 = G_0 A^T,  L'_j = A (G_parent^T G_j) A^T,
and the pose-bone quaternion is B_j^T L'_j B_j. The root bone's location is
B_0^T (P_0 - J'_0), since pose-bone locations live in the bone's rest frame.
"""

from __future__ import annotations

import math

import numpy as np

from .._engine import conventions, geometry, skeleton

A_YUP = conventions.A_YUP
PARENTS = skeleton.SMPL_PARENTS
NAMES = skeleton.SMPL_JOINT_NAMES
# The child a bone points at (the spine for the pelvis, the neck for spine3).
MAIN_CHILD = {0: 3, 9: 12}
MIN_BONE_LENGTH = 0.04


def rest_joints_zup(rest_joints: np.ndarray) -> np.ndarray:
    return np.asarray(rest_joints, dtype=np.float64) @ A_YUP.T


def bone_rest_frames(rest_zup: np.ndarray):
    """Per joint: (head, tail, B) with bone Y pointing at its main child (leaves continue the parent)."""
    children = {j: [c for c in range(24) if PARENTS[c] == j] for j in range(24)}
    heads, tails, frames = [], [], []
    for j in range(24):
        head = rest_zup[j]
        kids = children[j]
        if kids:
            target = rest_zup[MAIN_CHILD.get(j, kids[0])]
            direction = target - head
            length = max(np.linalg.norm(direction), MIN_BONE_LENGTH)
        else:
            direction = head - rest_zup[PARENTS[j]]
            length = max(0.5 * np.linalg.norm(direction), MIN_BONE_LENGTH)
        y = direction / max(np.linalg.norm(direction), 1e-9)
        up = np.array([0.0, 0.0, 1.0]) if abs(y[2]) < 0.9 else np.array([0.0, -1.0, 0.0])
        z = up - np.dot(up, y) * y
        z /= np.linalg.norm(z)
        x = np.cross(y, z)
        B = np.stack([x, y, z], axis=1)
        heads.append(head)
        tails.append(head + y * length)
        frames.append(B)
    return np.array(heads), np.array(tails), np.array(frames)


def pose_bone_channels(rotations: np.ndarray, joints_world: np.ndarray, rest_zup: np.ndarray,
                       bone_frames: np.ndarray):
    """rotations (M,24,3,3) = [global_orient_world, body_pose]; returns quaternions (M,24,4) w-first,
    continuous over time per bone, and the root location (M,3)."""
    R = np.asarray(rotations, dtype=np.float64)
    G = np.empty_like(R)
    G[:, 0] = R[:, 0]
    for j in range(1, 24):
        G[:, j] = G[:, PARENTS[j]] @ R[:, j]
    L = np.empty_like(R)
    L[:, 0] = G[:, 0] @ A_YUP.T
    L[:, 1:] = A_YUP @ R[:, 1:] @ A_YUP.T
    B = bone_frames
    Q = np.einsum("jba,mjbc,jcd->mjad", B, L, B)  # B^T L B
    quats = geometry.quat_continuous(geometry.matrix_to_quat(Q), axis=0)
    loc = (np.asarray(joints_world, dtype=np.float64)[:, 0] - rest_zup[0]) @ B[0]  # B0^T (P0 - J'0)
    return quats, loc


def camera_lens(intrinsics, width: int, height: int, sensor_mm: float = 36.0) -> dict:
    """Blender camera settings reproducing a pinhole camera (OpenCV pixel centres at integers)."""
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    if width >= height:
        fit, size_px, focal = "HORIZONTAL", width, fx
    else:
        fit, size_px, focal = "VERTICAL", height, fy
    return {
        "sensor_fit": fit,
        "sensor_width": sensor_mm,
        "sensor_height": sensor_mm,
        "lens": focal * sensor_mm / size_px,
        # Blender's image plane runs over [0, W]; OpenCV's pixel i covers [i - 0.5, i + 0.5].
        "shift_x": -((cx + 0.5) - width / 2.0) / size_px,
        "shift_y": ((cy + 0.5) - height / 2.0) / size_px,
    }


def camera_quaternions(R_wc: np.ndarray) -> np.ndarray:
    R_bl = conventions.opencv_to_blender_camera_rotation(R_wc)
    return geometry.quat_continuous(geometry.matrix_to_quat(R_bl), axis=0)


def fps_to_blender(fps: float) -> tuple[int, float]:
    """(render.fps, render.fps_base) with fps / fps_base == the video's rate (29.97 -> 30/1.001)."""
    rounded = round(fps)
    if abs(fps - rounded) < 1e-3:
        return int(rounded), 1.0
    ntsc = round(fps * 1.001)
    if abs(ntsc / 1.001 - fps) < 1e-3:
        return int(ntsc), 1.001
    base = max(1, math.ceil(fps))
    return base, base / fps
