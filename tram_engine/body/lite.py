"""Lite body backend: the SMPL skeleton fitted to BlazePose landmarks, in the camera frame.

BlazePose's world landmarks are metric and hip-centred with camera-aligned axes, so they give the
body's shape and rotations in the camera frame directly; the root translation comes from a
perspective fit of the posed metric skeleton to the 2D landmarks with the camera's focal length.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import gaussian_filter1d

from ..geometry import matrix_to_quat, quat_to_matrix
from ..skeleton import forward_kinematics, frame_runs
from .skeleton_fit import fit_skeleton

# BlazePose landmark index for the SMPL joints it observes directly.
DIRECT = {1: 23, 2: 24, 4: 25, 5: 26, 7: 27, 8: 28, 10: 31, 11: 32, 16: 11, 17: 12, 18: 13, 19: 14, 20: 15, 21: 16}
# Where SMPL's spine joints sit between the pelvis (0) and the neck (1), from the template skeleton.
SPINE_FRACTIONS = {3: 0.21, 6: 0.48, 9: 0.58}
PELVIS_ABOVE_HIPS = 0.09      # metres along the trunk, SMPL's pelvis joint over the hip joints
NECK_ABOVE_SHOULDERS = 0.06
ROTATION_SIGMA = 1.0          # frames
TRANSLATION_SIGMA = 2.0


@dataclass
class BodyTrack:
    track_id: int
    frames: np.ndarray          # (M,) video frame indices
    rotmats_cam: np.ndarray     # (M,24,3,3), entry 0 = global orientation in the camera frame
    transl_cam: np.ndarray      # (M,3) SMPL transl in the camera frame
    rest_joints: np.ndarray     # (24,3) SMPL canonical
    confidence: np.ndarray      # (M,)
    betas: np.ndarray | None = None     # (M,10) where an SMPL body model predicted them
    backend: str = "lite:skeleton-fit"
    warnings: list = field(default_factory=list)

    def joints_cam(self) -> np.ndarray:
        return forward_kinematics(self.rest_joints, self.rotmats_cam, self.transl_cam)[0]


def landmark_targets(world: np.ndarray):
    """(M,33,3) BlazePose world landmarks -> SMPL joint targets (M,24,3) and twist cues."""
    M = len(world)
    T = np.zeros((M, 24, 3))
    for j, k in DIRECT.items():
        T[:, j] = world[:, k]
    mid_hip = 0.5 * (world[:, 23] + world[:, 24])
    mid_sh = 0.5 * (world[:, 11] + world[:, 12])
    trunk = mid_sh - mid_hip
    up = trunk / np.maximum(np.linalg.norm(trunk, axis=-1, keepdims=True), 1e-9)
    T[:, 0] = mid_hip + PELVIS_ABOVE_HIPS * up
    T[:, 12] = mid_sh + NECK_ABOVE_SHOULDERS * up
    for j, w in SPINE_FRACTIONS.items():
        T[:, j] = (1 - w) * T[:, 0] + w * T[:, 12]
    T[:, 13] = 0.5 * (T[:, 12] + T[:, 16]) - 0.02 * up
    T[:, 14] = 0.5 * (T[:, 12] + T[:, 17]) - 0.02 * up
    T[:, 15] = 0.5 * (world[:, 7] + world[:, 8])
    T[:, 22] = 0.5 * (world[:, 19] + world[:, 17])
    T[:, 23] = 0.5 * (world[:, 20] + world[:, 18])
    cues = {
        "left_foot_up": world[:, 27] - world[:, 29],
        "right_foot_up": world[:, 28] - world[:, 30],
        "left_palm": world[:, 19] - world[:, 17],
        "right_palm": world[:, 20] - world[:, 18],
        "face": world[:, 0] - T[:, 15],
    }
    return T, cues


def root_translation(posed: np.ndarray, uv: np.ndarray, weight: np.ndarray, K) -> np.ndarray:
    """Per frame t minimising the algebraic reprojection error of posed (M,J,3) + t against uv (M,J,2)."""
    fx, fy, cx, cy = K
    M = len(posed)
    out = np.zeros((M, 3))
    for m in range(M):
        X, w = posed[m], np.sqrt(np.maximum(weight[m], 0))
        du, dv = uv[m, :, 0] - cx, uv[m, :, 1] - cy
        A = np.concatenate([np.stack([np.full_like(du, fx), np.zeros_like(du), -du], 1),
                            np.stack([np.zeros_like(dv), np.full_like(dv, fy), -dv], 1)])
        b = np.concatenate([du * X[:, 2] - fx * X[:, 0], dv * X[:, 2] - fy * X[:, 1]])
        ww = np.concatenate([w, w])
        out[m] = np.linalg.lstsq(A * ww[:, None], b * ww, rcond=None)[0]
    return out


def smooth_rotations(R: np.ndarray, frames: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing of rotations along time (per joint, quaternions on one hemisphere)."""
    if sigma <= 0:
        return R
    q = matrix_to_quat(R)
    out = q.copy()
    for run in frame_runs(frames):
        seg = q[run].copy()
        for i in range(1, len(seg)):
            flip = np.sum(seg[i] * seg[i - 1], axis=-1) < 0
            seg[i][flip] *= -1
        if len(seg) > 2:
            seg = gaussian_filter1d(seg, sigma, axis=0, mode="nearest")
        out[run] = seg / np.linalg.norm(seg, axis=-1, keepdims=True)
    return quat_to_matrix(out)


def smooth_positions(x: np.ndarray, frames: np.ndarray, sigma: float) -> np.ndarray:
    if sigma <= 0:
        return x
    out = x.copy()
    for run in frame_runs(frames):
        if run.stop - run.start > 2:
            out[run] = gaussian_filter1d(x[run], sigma, axis=0, mode="nearest")
    return out


def fit_body(people, intrinsics, height_m: float | None = None) -> BodyTrack:
    """A PeopleTrack -> the SMPL skeleton per detected frame in the camera frame."""
    det = np.flatnonzero(people.detected)
    if len(det) == 0:
        raise ValueError("no person was found in any frame")
    frames = people.start + det
    world = people.world_landmarks[det]
    targets, cues = landmark_targets(world)
    rest, R, _ = fit_skeleton(targets, cues, height_m=height_m)
    R = smooth_rotations(R, frames, ROTATION_SIGMA)
    posed, _ = forward_kinematics(rest, R)
    joints = list(DIRECT)
    uv = people.landmarks[det][:, [DIRECT[j] for j in joints], :2]
    vis = people.landmarks[det][:, [DIRECT[j] for j in joints], 2]
    t = root_translation(posed[:, joints], uv, vis, intrinsics)
    t = smooth_positions(t, frames, TRANSLATION_SIGMA)
    confidence = np.clip(vis.mean(axis=1), 0, 1)
    return BodyTrack(people.track_id, frames, R, t, rest, confidence)


def smpl_keypoints(track):
    """The track's detected BlazePose landmarks on the SMPL joints they observe, for judging a fit's
    reprojection (tram_engine.metrics.plausibility.Keypoints2D)."""
    from ..metrics.plausibility import Keypoints2D

    det = np.flatnonzero(track.detected)
    joints = tuple(DIRECT)
    lm = track.landmarks[det][:, [DIRECT[j] for j in joints]]
    return Keypoints2D(track.start + det, lm[..., :2], lm[..., 2], joints)

