"""Lite body backend: the SMPL skeleton fitted to BlazePose landmarks, in the camera frame.

BlazePose's world landmarks are metric and hip-centred with camera-aligned axes, so they give the
body's shape and rotations in the camera frame directly; the root translation comes from a
perspective fit of the posed metric skeleton to the 2D landmarks with the camera's focal length.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import gaussian_filter1d

from ..conventions import intrinsics_per_frame
from ..geometry import matrix_to_quat, quat_to_matrix
from ..skeleton import forward_kinematics, frame_runs
from .legs import swap_legs, untangled_legs
from .skeleton_fit import fit_skeleton

# BlazePose landmark index for the SMPL joints it observes directly.
DIRECT = {1: 23, 2: 24, 4: 25, 5: 26, 7: 27, 8: 28, 10: 31, 11: 32, 16: 11, 17: 12, 18: 13, 19: 14, 20: 15, 21: 16}
# Where SMPL's spine joints sit between the pelvis (0) and the neck (1), from the template skeleton.
SPINE_FRACTIONS = {3: 0.21, 6: 0.48, 9: 0.58}
PELVIS_ABOVE_HIPS = 0.09      # metres along the trunk, SMPL's pelvis joint over the hip joints
NECK_ABOVE_SHOULDERS = 0.06
FIT_VERSION = 3               # in the body stage's cache key; 2: turned-round frames bridged; 3: legs untangled
ROTATION_SIGMA = 1.0          # frames
TRANSLATION_SIGMA = 2.0
# BlazePose sometimes turns a body round for a frame or two (its front/back ambiguity): a pelvis
# this far (median) from its neighbours within FLIP_WINDOW frames is that, not a turn. The walker
# seen from behind flips by 154-175 degrees; a paraglider's erratic pelvis (56-128) is not bridged.
FLIP_DEG = 135.0
FLIP_WINDOW = 3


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
    """Per frame t minimising the algebraic reprojection error of posed (M,J,3) + t against uv (M,J,2).
    K: (4,) fx, fy, cx, cy, or (M,4) per frame (a zoom)."""
    M = len(posed)
    per_frame = np.broadcast_to(np.asarray(K, dtype=np.float64), (M, 4))
    out = np.zeros((M, 3))
    for m in range(M):
        fx, fy, cx, cy = per_frame[m]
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


def turned_round(root_rotations: np.ndarray, frames: np.ndarray, max_deg: float = FLIP_DEG,
                 window: int = FLIP_WINDOW) -> np.ndarray:
    """(M,) bool: frames whose root orientation is, in the median, more than max_deg from the
    frames within `window` of it (in its run of consecutive frames, at least two of them)."""
    R = np.asarray(root_rotations, dtype=np.float64)
    out = np.zeros(len(R), bool)
    for run in frame_runs(np.asarray(frames)):
        seg = R[run]
        n = len(seg)
        for i in range(n):
            near = [k for k in range(max(0, i - window), min(n, i + window + 1)) if k != i]
            if len(near) < 2:
                continue
            cos = (np.trace(np.einsum("ji,kjl->kil", seg[i], seg[near]), axis1=1, axis2=2) - 1) / 2
            out[run.start + i] = np.median(np.degrees(np.arccos(np.clip(cos, -1, 1)))) > max_deg
    return out


def bridge_rotations(R: np.ndarray, frames: np.ndarray, bad: np.ndarray) -> np.ndarray:
    """(M,J,3,3) with the `bad` frames' rotations interpolated (normalised quaternion blend, per
    joint) between the nearest good frames of their run, or copied from the one good side."""
    if not bad.any():
        return R
    q = matrix_to_quat(R)
    out = q.copy()
    for run in frame_runs(np.asarray(frames)):
        idx = np.arange(run.start, run.stop)
        good = idx[~bad[run]]
        if not len(good):
            continue
        for i in idx[bad[run]]:
            before, after = good[good < i], good[good > i]
            a = before[-1] if len(before) else after[0]
            b = after[0] if len(after) else a
            w = 0.0 if a == b else (i - a) / (b - a)
            qa, qb = q[a], q[b] * np.sign(np.sum(q[a] * q[b], axis=-1, keepdims=True) + 1e-12)
            blend = (1 - w) * qa + w * qb
            out[i] = blend / np.linalg.norm(blend, axis=-1, keepdims=True)
    return quat_to_matrix(out)


def labelled_landmarks(track) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A PeopleTrack's detected frames, and its landmarks and world landmarks on them with the legs
    the pose model swapped put back (tram_engine.body.legs)."""
    det = np.flatnonzero(track.detected)
    frames, landmarks = track.start + det, track.landmarks[det]
    swapped = untangled_legs(landmarks, frames)
    return frames, swap_legs(landmarks, swapped), swap_legs(track.world_landmarks[det], swapped)


def fit_body(people, intrinsics, height_m: float | None = None, focal_scale: np.ndarray | None = None) -> BodyTrack:
    """A PeopleTrack -> the SMPL skeleton per detected frame in the camera frame. Legs the pose model
    swapped are put back first; where it turned the body round for a frame or two, the rotations are
    bridged from the frames around (the smoothing would spread the turn to its neighbours: on the
    paraglider one such frame moved the body 1.2 m). focal_scale: (people.num_frames,) the focal of
    each of the track's frames relative to `intrinsics` (a zoom), or None."""
    if not people.detected.any():
        raise ValueError("no person was found in any frame")
    frames, landmarks, world = labelled_landmarks(people)
    targets, cues = landmark_targets(world)
    rest, R, _ = fit_skeleton(targets, cues, height_m=height_m)
    R = bridge_rotations(R, frames, turned_round(R[:, 0], frames))
    R = smooth_rotations(R, frames, ROTATION_SIGMA)
    posed, _ = forward_kinematics(rest, R)
    joints = list(DIRECT)
    uv = landmarks[:, [DIRECT[j] for j in joints], :2]
    vis = landmarks[:, [DIRECT[j] for j in joints], 2]
    if focal_scale is not None:
        intrinsics = intrinsics_per_frame(intrinsics, focal_scale, frames - people.start)
    t = root_translation(posed[:, joints], uv, vis, intrinsics)
    t = smooth_positions(t, frames, TRANSLATION_SIGMA)
    confidence = np.clip(vis.mean(axis=1), 0, 1)
    return BodyTrack(people.track_id, frames, R, t, rest, confidence)


def smpl_keypoints(track):
    """The track's detected BlazePose landmarks on the SMPL joints they observe, for judging a fit's
    reprojection (tram_engine.metrics.plausibility.Keypoints2D)."""
    from ..metrics.plausibility import Keypoints2D

    joints = tuple(DIRECT)
    frames, landmarks, _ = labelled_landmarks(track)
    lm = landmarks[:, [DIRECT[j] for j in joints]]
    return Keypoints2D(frames, lm[..., :2], lm[..., 2], joints)

