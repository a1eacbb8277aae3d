"""Gravity from the people: a person standing or walking upright is a plumb line.

A floor plane fitted to scene points can be a wall, a slope or a table, and one fitted to the feet
of two people standing apart leaves its tilt about the line between them free. Upright people fix
the tilt directly: the line from the ankles' midpoint to the neck points up wherever the torso and
the legs are in line (not while crouching, dribbling or bending). The monocular body's lean towards
the camera is uncertain by 5-15 degrees on real clips, so it is one candidate among others
(tram_engine.world.floor), not the rule.
"""

from __future__ import annotations

import numpy as np

PELVIS, LEFT_ANKLE, RIGHT_ANKLE, NECK = 0, 7, 8, 12
MAX_BEND_DEG = 15.0        # torso and legs within this angle: the person is upright
MIN_UPRIGHT_FRAMES = 10


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def upright_axes(joints: np.ndarray) -> np.ndarray:
    """joints (M,24,3) in any frame -> (K,3) unit body axes (ankles' midpoint to neck) of the
    frames where the person is upright."""
    ankles = 0.5 * (joints[:, LEFT_ANKLE] + joints[:, RIGHT_ANKLE])
    torso = _unit(joints[:, NECK] - joints[:, PELVIS])
    legs = _unit(joints[:, PELVIS] - ankles)
    straight = np.sum(torso * legs, axis=1) > np.cos(np.radians(MAX_BEND_DEG))
    return _unit(joints[straight, NECK] - ankles[straight])


def people_up(joints_per_person: list[np.ndarray]) -> tuple[np.ndarray, int] | None:
    """The people's up (unit, in the joints' frame) and how many upright frames gave it, or None
    when fewer than MIN_UPRIGHT_FRAMES frames are upright. Each person's median axis counts by
    their upright frames, so one person bent the whole take does not tilt the others."""
    axes, weights = [], []
    for joints in joints_per_person:
        a = upright_axes(np.asarray(joints, dtype=np.float64))
        if len(a):
            axes.append(_unit(np.median(a, axis=0)))
            weights.append(len(a))
    if sum(weights) < MIN_UPRIGHT_FRAMES:
        return None
    up = _unit(np.average(np.array(axes), axis=0, weights=weights))
    return up, int(sum(weights))


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(np.dot(_unit(a), _unit(b)), -1.0, 1.0))))
