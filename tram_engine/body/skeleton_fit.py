"""Fit the SMPL skeleton to 3D joint targets: a personal rest skeleton, then per-frame rotations.

Rotations are solved bone by bone, root first. Joints with several children (pelvis, spine3) take
the rotation that best maps their rest child offsets onto the targets (Kabsch). Single-child
bones take the rotation that points them at their child, with the twist about the bone fixed by
a second direction (the foot's forward direction for the legs, the elbow's bend or the palm for
the arms, the face for the neck); where that cue is missing or degenerate, the parent's frame
decides. Joint positions then match the targets up to bone-length differences.
"""

from __future__ import annotations

import numpy as np

from ..skeleton import SMPL_PARENTS, forward_kinematics, template_rest_joints

X, Y, Z = np.eye(3)
CHILD = {1: 4, 2: 5, 3: 6, 4: 7, 5: 8, 6: 9, 7: 10, 8: 11, 12: 15, 13: 16, 14: 17, 16: 18, 17: 19, 18: 20, 19: 21,
         20: 22, 21: 23}
LEAVES = (10, 11, 15, 22, 23)
# Template stature (head joint to the lower ankle, plus head top and sole) for the height option.
HEAD_TOP_ABOVE_HEAD_JOINT = 0.10
SOLE_BELOW_ANKLE = 0.07


def _normalize(v, eps=1e-9):
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, eps), n[..., 0]


def _frame(primary, secondary):
    """Rotation matrices whose columns are (primary, secondary made orthogonal, their cross product)."""
    p, _ = _normalize(primary)
    s = secondary - np.sum(secondary * p, axis=-1, keepdims=True) * p
    s, norm = _normalize(s)
    return np.stack([p, s, np.cross(p, s)], axis=-1), norm


def _kabsch(rest_offsets, target_offsets):
    """Per frame rotation R minimising sum |R a_k - b_k|^2. rest (K,3), target (M,K,3) -> (M,3,3)."""
    H = np.einsum("ka,mkb->mab", rest_offsets, target_offsets)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.swapaxes(Vt, 1, 2) @ np.swapaxes(U, 1, 2)))
    D = np.zeros_like(H)
    D[:, 0, 0] = D[:, 1, 1] = 1.0
    D[:, 2, 2] = d
    return np.swapaxes(Vt, 1, 2) @ D @ np.swapaxes(U, 1, 2)


def personal_rest_skeleton(targets: np.ndarray, valid: np.ndarray | None = None,
                           height_m: float | None = None) -> np.ndarray:
    """Template T-pose directions with each bone's length = the median target distance."""
    template = template_rest_joints()
    T = targets if valid is None else targets[valid]
    rest = np.zeros_like(template)
    for j in range(1, 24):
        p = SMPL_PARENTS[j]
        length = float(np.median(np.linalg.norm(T[:, j] - T[:, p], axis=-1)))
        direction, _ = _normalize(template[j] - template[p])
        rest[j] = rest[p] + direction * length
    if height_m:
        rest = scale_to_height(rest, height_m)
    return rest


def _joint_span(rest: np.ndarray) -> float:
    return float(rest[15, 1] - min(rest[7, 1], rest[8, 1]))


def stature(rest: np.ndarray) -> float:
    """Standing height of a rest skeleton: head joint to the lower ankle plus head top and sole."""
    return _joint_span(rest) + HEAD_TOP_ABOVE_HEAD_JOINT + SOLE_BELOW_ANKLE


def scale_to_height(rest: np.ndarray, height_m: float) -> np.ndarray:
    span = _joint_span(rest)
    return rest * ((height_m - HEAD_TOP_ABOVE_HEAD_JOINT - SOLE_BELOW_ANKLE) / span)


def fit_rotations(targets: np.ndarray, rest: np.ndarray, cues: dict | None = None) -> np.ndarray:
    """Global-to-local rotations (M,24,3,3) so that FK(rest, R) follows targets (M,24,3).

    cues (optional, each (M,3) in the targets' frame, NaN where unknown):
      'left_foot_up', 'right_foot_up': the foot's up direction (from the heel);
      'left_palm', 'right_palm': index minus pinky knuckle; 'face': nose minus mid-ears.
    """
    cues = cues or {}
    M = len(targets)
    G = np.zeros((M, 24, 3, 3))
    off = lambda j: rest[j] - rest[SMPL_PARENTS[j]]  # noqa: E731
    tgt = lambda j, k: targets[:, k] - targets[:, j]  # noqa: E731
    G[:, 0] = _kabsch(np.stack([off(1), off(2), off(3)]), np.stack([tgt(0, 1), tgt(0, 2), tgt(0, 3)], axis=1))

    def cue(name, fallback):
        value = cues.get(name)
        if value is None:
            return fallback
        bad = ~np.all(np.isfinite(value), axis=-1)
        return np.where(bad[:, None], fallback, value)

    def point(j, secondary_target, secondary_rest):
        """G_j from the direction to j's child and a second direction (rest vs target)."""
        c = CHILD[j]
        F_rest, _ = _frame(np.broadcast_to(rest[c] - rest[j], (M, 3)), np.broadcast_to(secondary_rest, (M, 3)))
        F_tgt, strength = _frame(tgt(j, c), secondary_target)
        parent_guess = G[:, SMPL_PARENTS[j]]
        # Where the second direction is degenerate, keep the parent's twist: swing only.
        F_fallback, _ = _frame(tgt(j, c), np.einsum("mab,b->ma", parent_guess, secondary_rest))
        F_tgt = np.where((strength < 1e-3)[:, None, None], F_fallback, F_tgt)
        return F_tgt @ np.swapaxes(F_rest, 1, 2)

    def axis(Gj, v):
        return np.einsum("mab,b->ma", Gj, v)

    # Legs: the foot's forward direction fixes the leg's twist.
    for side, (hip, knee, ankle, toe) in (("left", (1, 4, 7, 10)), ("right", (2, 5, 8, 11))):
        foot_fwd = tgt(ankle, toe)
        G[:, hip] = point(hip, foot_fwd, Z)
        G[:, knee] = point(knee, foot_fwd, Z)
        shin_up = tgt(ankle, knee)
        G[:, ankle] = point(ankle, cue(f"{side}_foot_up", shin_up), Y)
        G[:, toe] = G[:, ankle]
    # Spine: twist follows the hips' left-right axis, blending into the shoulders'.
    hips_lr = axis(G[:, 0], X)
    G[:, 9] = _kabsch(np.stack([off(12), off(13), off(14)]), np.stack([tgt(9, 12), tgt(9, 13), tgt(9, 14)], axis=1))
    chest_lr = axis(G[:, 9], X)
    G[:, 3] = point(3, hips_lr, X)
    G[:, 6] = point(6, hips_lr + chest_lr, X)
    chest_fwd = axis(G[:, 9], Z)
    G[:, 12] = point(12, cue("face", chest_fwd), Z)
    G[:, 15] = G[:, 12]
    for side, (collar, shoulder, elbow, wrist, hand) in (("left", (13, 16, 18, 20, 22)),
                                                          ("right", (14, 17, 19, 21, 23))):
        G[:, collar] = point(collar, chest_fwd, Z)
        bend = tgt(elbow, wrist)
        G[:, shoulder] = point(shoulder, bend, Z)
        palm = cue(f"{side}_palm", axis(G[:, shoulder], Z))
        G[:, elbow] = point(elbow, palm, Z)
        G[:, wrist] = point(wrist, palm, Z)
        G[:, hand] = G[:, wrist]
    L = np.empty_like(G)
    L[:, 0] = G[:, 0]
    for j in range(1, 24):
        L[:, j] = np.swapaxes(G[:, SMPL_PARENTS[j]], 1, 2) @ G[:, j]
    return L


def refine_rest_offsets(targets: np.ndarray, rest: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Each bone's rest offset = the median of its target offset seen from the fitted parent frame,
    so the skeleton takes the person's proportions (hip width, shoulder drop), not only bone lengths."""
    _, G = forward_kinematics(rest, R)
    new = np.zeros_like(rest)
    for j in range(1, 24):
        p = SMPL_PARENTS[j]
        local = np.einsum("mba,mb->ma", G[:, p], targets[:, j] - targets[:, p])
        new[j] = new[p] + np.median(local, axis=0)
    return new


def fit_skeleton(targets: np.ndarray, cues: dict | None = None, height_m: float | None = None,
                 rest: np.ndarray | None = None, refinements: int = 2):
    """(rest joints (24,3), local rotations (M,24,3,3), root offset (M,3)) with
    FK(rest, R, offset) ~ targets: offset places the fitted pelvis on the target pelvis."""
    if rest is None:
        rest = personal_rest_skeleton(targets)
        for _ in range(refinements):
            rest = refine_rest_offsets(targets, rest, fit_rotations(targets, rest, cues))
        if height_m:
            rest = scale_to_height(rest, height_m)
    R = fit_rotations(targets, rest, cues)
    posed, _ = forward_kinematics(rest, R)
    offset = targets[:, 0] - posed[:, 0]
    return rest, R, offset
