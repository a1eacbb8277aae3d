"""A procedural walk in SMPL rotations, written as an AMASS-style .npz, for scenes that must render
without the shared mocap (the `--demo` of a fresh install).

A walk at 1.2 m/s: each ankle is planted for half of the 1.1 s cycle and carried forward on a
lifted arc in the other half, the legs follow by inverse kinematics, the arms swing against the legs.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..geometry import matrix_to_axis_angle
from ..skeleton import template_rest_joints

FPS = 120.0
CYCLE_S = 1.1            # two steps
SPEED_MPS = 1.2
PELVIS_HEIGHT_M = 0.86   # knees kept a little bent, so every foot target is in reach
LIFT_M = 0.10            # swing-foot clearance
ANKLE_HEIGHT_M = 0.08    # the template's toe sole is 8 cm below its ankle joint: a level foot rests its toe on z = 0
ARM_DEG, ELBOW_DEG, ARM_DOWN_DEG = 15.0, 20.0, 72.0
LEGS = ((1, 4, 7, 0.0), (2, 5, 8, 0.5))        # hip, knee, ankle, phase offset (cycles)
ARMS = ((16, 18, -1.0, 0.5), (17, 19, 1.0, 0.0))  # shoulder, elbow, side, phase offset


def _rx(rad):
    R = np.zeros(np.shape(rad) + (3, 3))
    R[..., 0, 0] = 1
    R[..., 1, 1], R[..., 1, 2], R[..., 2, 1], R[..., 2, 2] = np.cos(rad), -np.sin(rad), np.sin(rad), np.cos(rad)
    return R


def _rz(rad):
    R = np.zeros(np.shape(rad) + (3, 3))
    R[..., 2, 2] = 1
    R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1] = np.cos(rad), -np.sin(rad), np.sin(rad), np.cos(rad)
    return R


def ankle_path(t: np.ndarray, offset: float) -> np.ndarray:
    """(N,2) forward position and height of one ankle: planted for half the cycle, then carried one
    stride forward on a lifted arc."""
    stride = SPEED_MPS * CYCLE_S
    phase = t / CYCLE_S + offset
    k, f = np.floor(phase), phase % 1.0
    swing = np.clip(2 * f - 1, 0, 1)                     # 0 while planted, 0..1 during the swing
    ease = 0.5 - 0.5 * np.cos(np.pi * swing)
    x = (k + ease - offset + 0.25) * stride              # planted from a quarter stride ahead to a quarter behind
    return np.stack([x, ANKLE_HEIGHT_M + LIFT_M * np.sin(np.pi * swing)], 1)


def _sagittal(v: np.ndarray) -> float:
    """Forward angle (about the body's X) of a canonical-frame vector hanging along -Y."""
    return float(np.arctan2(v[2], -v[1]))


def walk(seconds: float) -> tuple[np.ndarray, np.ndarray]:
    """(rotations (N,24,3,3), root positions (N,3)) at FPS, walking along +X with Z up.

    The legs are solved by two-bone IK onto the ankle paths from a pelvis moving at constant
    speed, so a planted foot stays exactly where it is and no foot goes through the floor. SMPL's
    body frame is Y up facing +Z: a positive forward angle is a negative turn about X.
    """
    J = template_rest_joints()
    n = int(round(seconds * FPS))
    t = np.arange(n) / FPS
    R = np.repeat(np.eye(3)[None, None], n, 0).repeat(J.shape[0], 1)
    R[:, 0] = _rz(np.pi / 2) @ _rx(np.pi / 2)
    trans = np.stack([SPEED_MPS * t, np.zeros(n), np.full(n, PELVIS_HEIGHT_M)], 1)
    for hip, knee, ankle, offset in LEGS:
        thigh, shin = J[knee] - J[hip], J[ankle] - J[knee]
        l1, l2 = np.linalg.norm(thigh), np.linalg.norm(shin)
        target = ankle_path(t, offset)
        dx, dz = target[:, 0] - trans[:, 0], (trans[:, 2] + J[hip, 1]) - target[:, 1]
        reach = np.minimum(np.hypot(dx, dz), l1 + l2 - 1e-6)
        bend = np.pi - np.arccos(np.clip((l1 ** 2 + l2 ** 2 - reach ** 2) / (2 * l1 * l2), -1, 1))
        thigh_fwd = np.arctan2(dx, dz) + np.arccos(np.clip((l1 ** 2 + reach ** 2 - l2 ** 2) / (2 * l1 * reach), -1, 1))
        shin_fwd = thigh_fwd - bend
        hip_turn = thigh_fwd - _sagittal(thigh)
        knee_turn = (shin_fwd - _sagittal(shin)) - hip_turn
        R[:, hip], R[:, knee] = _rx(-hip_turn), _rx(-knee_turn)
        R[:, ankle] = _rx(hip_turn + knee_turn)           # the foot stays level
    phase = 2 * np.pi * t / CYCLE_S
    for shoulder, elbow, side, offset in ARMS:
        R[:, shoulder] = _rx(-np.radians(ARM_DEG) * np.sin(phase + 2 * np.pi * offset)) @ _rz(
            np.full(n, side * np.radians(ARM_DOWN_DEG)))
        R[:, elbow] = _rx(np.full(n, -np.radians(ELBOW_DEG)))
    return R, trans


def write_walk(path: str | Path, seconds: float = 8.0) -> Path:
    """The walk as AMASS keys (poses: 52 joints of axis-angle, trans, mocap_framerate)."""
    rotations, trans = walk(seconds)
    poses = np.zeros((len(rotations), 156))
    poses[:, :66] = matrix_to_axis_angle(rotations[:, :22]).reshape(len(rotations), 66)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, poses=poses, trans=trans, mocap_framerate=np.array(FPS))
    tmp.replace(path)
    return path
