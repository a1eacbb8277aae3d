"""Planted feet held still: over each stance the foot keeps one place and orientation, reached by
turning the leg (two-bone IK on hip and knee, the ankle set to the held orientation). The body's
root and every other joint stay as they were."""

from __future__ import annotations

import numpy as np

from ..geometry import axis_angle_to_matrix, matrix_to_axis_angle, orthonormalize
from ..skeleton import forward_kinematics, frame_runs

BLEND_FRAMES = 3                  # the hold fades in and out over this many frames either side
LEGS = ((1, 4, 7, 10), (2, 5, 8, 11))   # (hip, knee, ankle, toe), left and right


def true_spans(flags: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) of each run of True."""
    padded = np.concatenate([[False], np.asarray(flags, bool), [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return list(zip(edges[::2], edges[1::2]))


def _mean_rotation(R: np.ndarray) -> np.ndarray:
    return orthonormalize(R.sum(axis=0))


def _hold_targets(position: np.ndarray, orientation: np.ndarray, stance: np.ndarray, frames: np.ndarray):
    """Per frame: the held ankle position and orientation and how much of the hold applies (0..1).
    Each stance holds its median position and mean orientation; the weight fades to 0 over
    BLEND_FRAMES frames outside it."""
    M = len(frames)
    weight = np.zeros(M)
    held_p, held_R = position.copy(), orientation.copy()
    for run in frame_runs(frames):
        for start, stop in true_spans(stance[run]):
            a, b = run.start + start, run.start + stop
            p, R = np.median(position[a:b], axis=0), _mean_rotation(orientation[a:b])
            lo, hi = max(run.start, a - BLEND_FRAMES), min(run.stop, b + BLEND_FRAMES)
            for i in range(lo, hi):
                w = 1.0 if a <= i < b else 1.0 - (a - i if i < a else i - b + 1) / (BLEND_FRAMES + 1)
                if w > weight[i]:
                    weight[i], held_p[i], held_R[i] = w, p, R
    return held_p, held_R, weight


def _leg_ik(G: np.ndarray, P: np.ndarray, rest: np.ndarray, leg, target_p: np.ndarray, target_R: np.ndarray):
    """In place on the global rotations G (N,24,3,3): hip and knee turned so the ankle reaches
    target_p (N,3) as near as the leg's lengths allow, keeping the knee's bending plane, and the
    ankle's global orientation set to target_R. P (N,24,3): the joints before."""
    hip, knee, ankle, _ = leg
    upper = np.linalg.norm(rest[knee] - rest[hip])
    lower = np.linalg.norm(rest[ankle] - rest[knee])
    h, k, a = P[:, hip], P[:, knee], P[:, ankle]
    reach = np.clip(np.linalg.norm(target_p - h, axis=1), abs(upper - lower) + 1e-4, (upper + lower) * (1 - 1e-4))
    to_hip, to_ankle = h - k, a - k
    lengths = np.linalg.norm(to_hip, axis=1) * np.linalg.norm(to_ankle, axis=1)
    cos_now = np.einsum("ni,ni->n", to_hip, to_ankle) / lengths
    cos_new = (upper ** 2 + lower ** 2 - reach ** 2) / (2 * upper * lower)
    bend = np.arccos(np.clip(cos_new, -1, 1)) - np.arccos(np.clip(cos_now, -1, 1))
    axis = np.cross(to_hip, to_ankle)
    norm = np.linalg.norm(axis, axis=1)
    straight = norm < 1e-6
    # A straight knee has no bending plane: it bends about its own x axis, as SMPL's knees do.
    axis[straight] = -G[straight, knee, :, 0]
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    knee_turn = axis_angle_to_matrix(axis * bend[:, None])
    a_bent = k + np.einsum("nij,nj->ni", knee_turn, to_ankle)
    swing = _rotations_between(a_bent - h, target_p - h)
    G[:, hip] = swing @ G[:, hip]
    G[:, knee] = swing @ knee_turn @ G[:, knee]
    G[:, ankle] = target_R


def _rotations_between(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    u = u / np.linalg.norm(u, axis=1, keepdims=True)
    v = v / np.linalg.norm(v, axis=1, keepdims=True)
    axis = np.cross(u, v)
    angle = np.arctan2(np.linalg.norm(axis, axis=1), np.einsum("ni,ni->n", u, v))
    unit = axis / np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-12)
    return axis_angle_to_matrix(unit * angle[:, None])


def hold_planted_feet(person, stance: np.ndarray) -> None:
    """In place: over each stance (M,2) the foot keeps one position and orientation, reached by
    turning that leg's hip, knee and ankle; the body's root and the other joints stay. The world
    joints and the camera-frame joints follow the new leg rotations."""
    frames = np.asarray(person.frames)
    rest = np.asarray(person.rest_joints, dtype=np.float64)
    local = person.rotations.copy()
    P, G = forward_kinematics(rest, local, person.transl_world)
    for side, leg in enumerate(LEGS):
        hip, knee, ankle, _ = leg
        held_p, held_R, weight = _hold_targets(P[:, ankle], G[:, ankle], stance[:, side], frames)
        on = weight > 0
        if not on.any():
            continue
        w = weight[on, None]
        target_p = P[on, ankle] + w * (held_p[on] - P[on, ankle])
        relative = np.einsum("nji,njk->nik", G[on, ankle], held_R[on])
        target_R = G[on, ankle] @ axis_angle_to_matrix(matrix_to_axis_angle(relative) * w)
        Gs = G[on].copy()
        _leg_ik(Gs, P[on], rest, leg, target_p, target_R)
        parent_of_hip = Gs[:, 0]
        local[on, hip] = np.swapaxes(parent_of_hip, -1, -2) @ Gs[:, hip]
        local[on, knee] = np.swapaxes(Gs[:, hip], -1, -2) @ Gs[:, knee]
        local[on, ankle] = np.swapaxes(Gs[:, knee], -1, -2) @ Gs[:, ankle]
        P, G = forward_kinematics(rest, local, person.transl_world)
    person.body_pose = local[:, 1:]
    person.joints_world = P
    cam = np.concatenate([person.global_orient_cam[:, None], person.body_pose], axis=1)
    person.joints_cam = forward_kinematics(rest, cam, person.transl_cam)[0]
