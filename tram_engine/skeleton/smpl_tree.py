"""SMPL's 24-joint kinematic tree and forward kinematics.

SMPL's posed joints are exactly the forward kinematics of its rest joints J(betas): pose
blend shapes move vertices, not joints. So a consumer that has the rest joints and the 24
rotations can rebuild every joint position without the SMPL model file.
"""

from __future__ import annotations

import numpy as np

SMPL_JOINT_NAMES = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck",
    "left_collar", "right_collar", "head", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hand", "right_hand",
)
SMPL_PARENTS = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21)
NUM_JOINTS = 24
LEFT_FOOT_JOINTS = (7, 10)   # ankle, toes
RIGHT_FOOT_JOINTS = (8, 11)
# Height of SMPL's ankle and toe joints above the shoe sole, in metres on an adult body
# (template leg, hip to ankle, 0.81 m).
ABOVE_SOLE = {7: 0.07, 8: 0.07, 10: 0.02, 11: 0.02}
TEMPLATE_LEG_LENGTH = 0.81


def forward_kinematics(rest_joints: np.ndarray, local_rotations: np.ndarray,
                       root_translation: np.ndarray | None = None,
                       root_rotation: np.ndarray | None = None):
    """Pose a skeleton.

    rest_joints: (24,3) or (...,24,3) joint positions in the rest pose.
    local_rotations: (...,24,3,3); entry 0 is the global orientation about the root joint.
    root_translation: (...,3) SMPL-style `transl`, added after posing (so the posed root sits at
        rest_joints[0] + transl).
    root_rotation: optional (...,3,3) applied on top of everything, about the origin (a change
        of world frame).
    Returns (joints (...,24,3), global rotations (...,24,3,3)).
    """
    R = np.asarray(local_rotations, dtype=np.float64)
    J = np.asarray(rest_joints, dtype=np.float64)
    batch = R.shape[:-3]
    J = np.broadcast_to(J, batch + (NUM_JOINTS, 3))
    G = np.empty(batch + (NUM_JOINTS, 3, 3))
    P = np.empty(batch + (NUM_JOINTS, 3))
    G[..., 0, :, :] = R[..., 0, :, :]
    P[..., 0, :] = J[..., 0, :]
    for j in range(1, NUM_JOINTS):
        p = SMPL_PARENTS[j]
        G[..., j, :, :] = G[..., p, :, :] @ R[..., j, :, :]
        bone = J[..., j, :] - J[..., p, :]
        P[..., j, :] = P[..., p, :] + np.einsum("...ij,...j->...i", G[..., p, :, :], bone)
    if root_translation is not None:
        P = P + np.asarray(root_translation, dtype=np.float64)[..., None, :]
    if root_rotation is not None:
        A = np.asarray(root_rotation, dtype=np.float64)
        P = np.einsum("...ij,...kj->...ki", A, P)
        G = np.einsum("...ij,...kjl->...kil", A, G)
    return P, G


def frame_runs(frames: np.ndarray, max_step: float = 1) -> list[slice]:
    """Slices of consecutive frame indices (a track's detections can have gaps); with max_step > 1,
    gaps up to that many frames from one detection to the next stay inside a run."""
    frames = np.asarray(frames)
    breaks = np.flatnonzero((np.diff(frames) > max_step) | (np.diff(frames) < 1)) + 1
    edges = np.concatenate([[0], breaks, [len(frames)]])
    return [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]


def local_from_global(global_rotations: np.ndarray) -> np.ndarray:
    """Inverse of the rotation part of forward kinematics."""
    G = np.asarray(global_rotations, dtype=np.float64)
    L = np.empty_like(G)
    L[..., 0, :, :] = G[..., 0, :, :]
    for j in range(1, NUM_JOINTS):
        L[..., j, :, :] = np.swapaxes(G[..., SMPL_PARENTS[j], :, :], -1, -2) @ G[..., j, :, :]
    return L


# A generic rest skeleton in SMPL's canonical frame (Y up, body facing +Z, its left on +X),
# T-pose, for a 1.70 m adult: offsets of each joint from its parent in metres. Our own
# proportions from standard anthropometric ratios of stature (not taken from the SMPL model);
# used when no SMPL model file or personal skeleton is available.
_TEMPLATE_OFFSETS = {
    1: (0.085, -0.090, 0.000),    # hips
    2: (-0.085, -0.090, 0.000),
    3: (0.000, 0.110, -0.015),    # spine1
    4: (0.005, -0.400, 0.000),    # knees (thigh)
    5: (-0.005, -0.400, 0.000),
    6: (0.000, 0.135, 0.010),     # spine2
    7: (0.000, -0.410, -0.030),   # ankles (shank)
    8: (0.000, -0.410, -0.030),
    9: (0.000, 0.055, 0.005),     # spine3
    10: (0.000, -0.060, 0.130),   # toes
    11: (0.000, -0.060, 0.130),
    12: (0.000, 0.215, -0.030),   # neck
    13: (0.075, 0.120, -0.010),   # collars
    14: (-0.075, 0.120, -0.010),
    15: (0.000, 0.090, 0.045),    # head
    16: (0.110, 0.030, -0.010),   # shoulders
    17: (-0.110, 0.030, -0.010),
    18: (0.260, 0.000, 0.000),    # elbows (upper arm)
    19: (-0.260, 0.000, 0.000),
    20: (0.250, 0.000, 0.000),    # wrists (forearm)
    21: (-0.250, 0.000, 0.000),
    22: (0.085, -0.005, 0.000),   # hands
    23: (-0.085, -0.005, 0.000),
}
_TEMPLATE_HEIGHT = 1.70


def template_rest_joints(height_m: float = _TEMPLATE_HEIGHT) -> np.ndarray:
    """Generic T-pose rest joints (24,3), pelvis at the origin, scaled to a stature in metres."""
    J = np.zeros((NUM_JOINTS, 3))
    for j in range(1, NUM_JOINTS):
        J[j] = J[SMPL_PARENTS[j]] + np.asarray(_TEMPLATE_OFFSETS[j])
    return J * (float(height_m) / _TEMPLATE_HEIGHT)
