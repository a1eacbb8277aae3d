"""Left and right legs that the pose model swapped, put back (numpy only).

BlazePose swaps the labels of a walker's legs for runs of 5-10 frames, mostly in side views (on the
rendered walk-along 46 of 240 frames, in 2D and 3D alike), so the fitted body swings the planted
foot and plants the swinging one. A swap shows in the labelled trajectories as jumps in
acceleration where it starts and ends. Per run of consecutive frames, a Viterbi pass over the
label choice of each frame (as detected, or legs swapped) finds the choice whose leg landmarks
move most smoothly: the cost is their acceleration (pixels per frame squared, over the body's
height), plus SWAP_PENALTY for each swapped frame, so an unclear case keeps the detector's labels.
"""

from __future__ import annotations

import numpy as np

from ..skeleton import frame_runs

LEFT_LEG = (25, 27, 29, 31)     # BlazePose knee, ankle, heel, foot index
RIGHT_LEG = (26, 28, 30, 32)
# Frames left wrongly labelled: rendered walk-along 46 -> 24 of 240, orbit 18 -> 15 (0.05 found more
# on the walk-along and added 18 false swaps on the orbit; 0.5 found almost none).
SWAP_PENALTY = 0.2


def swap_legs(landmarks: np.ndarray, swapped: np.ndarray) -> np.ndarray:
    """(M,33,D) with the left and right leg landmarks exchanged where `swapped`."""
    out = np.array(landmarks, copy=True)
    rows = np.flatnonzero(swapped)
    out[np.ix_(rows, LEFT_LEG)] = landmarks[np.ix_(rows, RIGHT_LEG)]
    out[np.ix_(rows, RIGHT_LEG)] = landmarks[np.ix_(rows, LEFT_LEG)]
    return out


def _smoothest_labels(uv: np.ndarray, size: np.ndarray, penalty: float) -> np.ndarray:
    """One run: (T,33,2) pixels, (T,) body heights -> (T,) bool, the frames to swap."""
    T = len(uv)
    if T < 3:
        return np.zeros(T, bool)
    left, right = uv[:, list(LEFT_LEG)], uv[:, list(RIGHT_LEG)]
    legs = np.stack([np.stack([left, right], 1), np.stack([right, left], 1)])    # (label, T, side, joint, 2)
    cost = penalty * np.add.outer(np.arange(2), np.arange(2)).astype(float)       # state: labels at (t-1, t)
    back = []
    for t in range(2, T):
        step = np.empty((2, 2, 2))                                              # (a, b, c): labels t-2, t-1, t
        for a in range(2):
            for b in range(2):
                accel = legs[:, t] - 2 * legs[b, t - 1] + legs[a, t - 2]        # for both c
                step[a, b] = np.linalg.norm(accel, axis=-1).sum(axis=(1, 2)) / max(size[t], 1.0)
        total = cost[:, :, None] + step + penalty * np.arange(2)[None, None, :]
        back.append(np.argmin(total, axis=0))                                   # (b, c) -> best a
        cost = np.min(total, axis=0)
    b, c = np.unravel_index(int(np.argmin(cost)), cost.shape)
    labels = [c, b]
    for best_a in reversed(back):
        labels.append(best_a[labels[-1], labels[-2]])
    return np.array(labels[::-1], bool)


def untangled_legs(landmarks: np.ndarray, frames: np.ndarray, penalty: float = SWAP_PENALTY) -> np.ndarray:
    """landmarks (M,33,3) pixels and visibility of one person, frames (M,) -> (M,) bool, the frames
    whose leg labels are swapped."""
    landmarks = np.asarray(landmarks, dtype=np.float64)
    size = np.ptp(landmarks[:, :, 1], axis=1)
    out = np.zeros(len(landmarks), bool)
    for run in frame_runs(np.asarray(frames)):
        out[run] = _smoothest_labels(landmarks[run, :, :2], size[run], penalty)
    return out
