"""Keyframe selection by image motion, and static-camera detection.

Corners are tracked with pyramidal Lucas-Kanade from the last keyframe, off the person masks;
a new keyframe starts when the median displacement passes a fraction of the image width (or the
track is mostly lost). A camera whose frames never move that far from the first frame is static,
the same test TRAM makes with DROID's keyframes.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

KEYFRAME_FLOW_FRACTION = 0.025   # of the image width: 16 px at 640
MAX_GAP = 12                     # frames between keyframes at most
MIN_TRACKED = 0.5                # keep at least half of the corners, else a new keyframe


@dataclass
class KeyframeSelection:
    keyframes: list
    static: bool
    max_motion_px: float


def _corners(gray: np.ndarray, mask: np.ndarray | None) -> np.ndarray | None:
    allowed = None if mask is None else (mask == 0).astype(np.uint8) * 255
    pts = cv2.goodFeaturesToTrack(gray, maxCorners=400, qualityLevel=0.01, minDistance=max(4, gray.shape[1] // 80),
                                  mask=allowed, blockSize=7)
    return pts


def select_keyframes(grays, masks=None, flow_fraction: float = KEYFRAME_FLOW_FRACTION,
                     max_gap: int = MAX_GAP) -> KeyframeSelection:
    """grays: list of uint8 images (one per frame); masks: list of person masks (non-zero = person) or None."""
    n = len(grays)
    if n == 0:
        raise ValueError("no frames")
    width = grays[0].shape[1]
    threshold = flow_fraction * width
    keyframes = [0]
    ref = grays[0]
    ref_pts = _corners(ref, None if masks is None else masks[0])
    max_motion = 0.0
    first_pts = ref_pts
    for i in range(1, n):
        motion, kept = _median_motion(ref, grays[i], ref_pts)
        from_first, _ = _median_motion(grays[0], grays[i], first_pts)
        max_motion = max(max_motion, from_first)
        if motion > threshold or kept < MIN_TRACKED or i - keyframes[-1] >= max_gap:
            keyframes.append(i)
            ref = grays[i]
            ref_pts = _corners(ref, None if masks is None else masks[i])
    static = max_motion <= threshold
    if keyframes[-1] != n - 1:
        keyframes.append(n - 1)
    return KeyframeSelection(keyframes=keyframes, static=static, max_motion_px=float(max_motion))


def _median_motion(a: np.ndarray, b: np.ndarray, pts) -> tuple[float, float]:
    if pts is None or len(pts) < 8:
        return float("inf"), 0.0
    nxt, status, _ = cv2.calcOpticalFlowPyrLK(a, b, pts, None, winSize=(21, 21), maxLevel=3)
    ok = status.ravel() == 1
    if ok.sum() < 8:
        return float("inf"), ok.mean()
    d = np.linalg.norm((nxt - pts).reshape(-1, 2)[ok], axis=1)
    return float(np.median(d)), float(ok.mean())
