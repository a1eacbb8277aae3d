"""Foot locking and floor snap on joint positions, plain numpy.

Foot locking: while a foot is in contact its ankle and toe joints are pinned horizontally where
they stood (the mean of the contact run), with smooth blends over a few frames either side of
each run; heights are kept, so heel and toe still lift and roll. The leg reaches the ankle pin by
two-bone IK (hip fixed, knee kept in the plane of hip, target and the old knee, so it keeps
pointing the same way, bone lengths kept); the foot then turns about the ankle towards the toe pin.
"""

from __future__ import annotations

import numpy as np

from .._engine import skeleton
from ..retarget.solve import min_rotation

# The engine's ankle and toe heights above the sole, as fractions of the hip-knee-ankle leg
# length, so they fit any body size.
ANKLE_ABOVE_SOLE = skeleton.ABOVE_SOLE[7] / skeleton.TEMPLATE_LEG_LENGTH
TOE_ABOVE_SOLE = skeleton.ABOVE_SOLE[10] / skeleton.TEMPLATE_LEG_LENGTH


def runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) of each run of True."""
    f = np.r_[False, np.asarray(flags, dtype=bool), False].astype(np.int8)
    d = np.diff(f)
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def lock_weights(flags: np.ndarray, blend: int):
    """(weight (F,), run index (F,)): 1 inside a contact run, easing to 0 over `blend` frames
    outside it (smoothstep); the run index says which run's pin a frame blends towards (-1: none)."""
    n = len(flags)
    weight = np.zeros(n)
    owner = np.full(n, -1)
    t = np.arange(n)
    for r, (a, b) in enumerate(runs(flags)):
        dist = np.maximum(np.maximum(a - t, t - (b - 1)), 0).astype(np.float64)
        u = np.clip(1.0 - dist / (blend + 1.0), 0.0, 1.0)
        w = u * u * (3.0 - 2.0 * u)
        better = w > weight
        weight[better], owner[better] = w[better], r
    return weight, owner


def pinned_targets(joint: np.ndarray, flags: np.ndarray, blend: int) -> tuple[np.ndarray, np.ndarray]:
    """Where a foot joint should be (F,3): its horizontal position eased onto the mean of each
    contact run, its height unchanged; and the lock weight (F,)."""
    weight, owner = lock_weights(flags, blend)
    pins = np.array([joint[a:b, :2].mean(axis=0) for a, b in runs(flags)]).reshape(-1, 2)
    target = joint.copy()
    on = owner >= 0
    target[on, :2] = joint[on, :2] + weight[on, None] * (pins[owner[on]] - joint[on, :2])
    return target, weight


def two_bone_ik(hip, knee, ankle, target):
    """Rotations (F,3,3) to apply (in world space, about the hip and the knee) so that the
    ankle reaches `target`: thigh' = D1 thigh, shin' = D2 D1 shin. Also the new knee (F,3)."""
    l1 = np.linalg.norm(knee - hip, axis=-1)
    l2 = np.linalg.norm(ankle - knee, axis=-1)
    to_target = target - hip
    d = np.linalg.norm(to_target, axis=-1)
    d = np.clip(d, np.abs(l1 - l2) + 1e-6, (l1 + l2) * (1 - 1e-6))
    axis = to_target / np.maximum(np.linalg.norm(to_target, axis=-1, keepdims=True), 1e-12)
    # Bend direction: the old knee's offset from the hip-target line.
    bend = (knee - hip) - np.sum((knee - hip) * axis, axis=-1, keepdims=True) * axis
    fallback = (ankle - hip) - np.sum((ankle - hip) * axis, axis=-1, keepdims=True) * axis
    bend = np.where(np.linalg.norm(bend, axis=-1, keepdims=True) > 1e-9, bend, fallback)
    bend /= np.maximum(np.linalg.norm(bend, axis=-1, keepdims=True), 1e-12)
    along = (l1 ** 2 - l2 ** 2 + d ** 2) / (2 * d)
    up = np.sqrt(np.maximum(l1 ** 2 - along ** 2, 0.0))
    new_knee = hip + along[:, None] * axis + up[:, None] * bend
    reached = hip + d[:, None] * axis
    D1 = min_rotation(knee - hip, new_knee - hip)
    shin_after = np.einsum("fij,fj->fi", D1, ankle - knee)
    D2 = min_rotation(shin_after, reached - new_knee)
    return D1, D2, new_knee


def floor_offset(ankle: np.ndarray, toe: np.ndarray, flags: np.ndarray, leg: float, floor: float = 0.0) -> float:
    """Vertical shift that puts the soles of contact frames on the floor (median over contact
    frames of the lower of ankle and toe, each less its height above the sole). ankle/toe: (F,2,3)
    for the left and right foot, flags (F,2)."""
    flags = np.asarray(flags, dtype=bool)
    sole = np.minimum(ankle[..., 2] - ANKLE_ABOVE_SOLE * leg, toe[..., 2] - TOE_ABOVE_SOLE * leg)
    if not flags.any():
        return float(floor - np.min(sole))
    return float(floor - np.median(sole[flags]))


def estimate_contacts(ankle: np.ndarray, toe: np.ndarray, fps: float, leg: float, floor: float = 0.0,
                      height: float = 0.06, speed: float = 0.5) -> np.ndarray:
    """(F,2) contacts from the motion when a take carries none: the sole near the floor and the
    foot slow (thresholds in metres and m/s for a 0.81 m leg, scaled to the rig)."""
    scale = leg / 0.81
    sole = np.minimum(ankle[..., 2] - ANKLE_ABOVE_SOLE * leg, toe[..., 2] - TOE_ABOVE_SOLE * leg)
    v = np.linalg.norm(np.gradient(ankle[..., :2], axis=0), axis=-1) * fps
    return (sole - floor < height * scale) & (v < speed * scale)
