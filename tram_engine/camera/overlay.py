"""Screen-fixed overlays: scoreboards, channel logos, captions burned into the picture.

They stay put while the camera moves, so to the camera stage they are a second, static
background: their corners pulled a panning broadcast clip's homography fit to 100% parallax, and
the clip failed to reconstruct. A pixel with texture that is unchanged between two frames whose
background moved is on the screen, not in the scene; where that holds in every moving pair of a
clip's sampled frames, the pixel is masked out of the camera stage like a person. (In some pairs
only, it was far buildings ahead of a camera walking down a street.)
"""

from __future__ import annotations

import cv2
import numpy as np

SAMPLE_FRAMES = 9            # frames spread over the clip; the pairs are consecutive ones of these
MIN_PAIR_MOTION_PX = 2.0     # at 640 px: a pair whose background moved less says nothing
UNCHANGED_GREY = 6           # a screen-fixed pixel differs less than this (JPEG noise) between frames
TEXTURE_GRADIENT = 40        # Sobel magnitude: flat regions (sky, grass) are unchanged in any case
MIN_BLOB_SHARE = 2e-4        # of the image: smaller unchanged specks are chance
MAX_OVERLAY_SHARE = 0.3      # a larger "overlay" means the camera did not really move: none


def _background_motion(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None) -> float:
    """The 75th percentile of corner displacement: a share of unmoving overlay corners must not hide
    the background's motion."""
    allowed = None if mask is None else (mask == 0).astype(np.uint8) * 255
    # A low quality floor: the sharp corners of an overlay must not be the only ones picked.
    pts = cv2.goodFeaturesToTrack(a, maxCorners=400, qualityLevel=0.001, minDistance=max(4, a.shape[1] // 80),
                                  mask=allowed, blockSize=7)
    if pts is None or len(pts) < 8:
        return 0.0
    nxt, status, _ = cv2.calcOpticalFlowPyrLK(a, b, pts, None, winSize=(21, 21), maxLevel=3)
    ok = status.ravel() == 1
    if ok.sum() < 8:
        return 0.0
    return float(np.percentile(np.linalg.norm((nxt - pts).reshape(-1, 2)[ok], axis=1), 75))


def screen_fixed_mask(grays, masks=None) -> np.ndarray | None:
    """grays: uint8 frames at the processing size; masks: person masks (non-zero = person) or None.
    Returns a uint8 mask (1 = overlay), or None when the clip has no overlay or never moves."""
    n = len(grays)
    if n < 2:
        return None
    h, w = grays[0].shape
    picks = sorted(set(np.linspace(0, n - 1, min(n, SAMPLE_FRAMES)).round().astype(int).tolist()))
    votes = np.zeros((h, w), np.int32)
    moving = 0
    for a, b in zip(picks, picks[1:]):
        ga, gb = grays[a], grays[b]
        if _background_motion(ga, gb, None if masks is None else masks[a]) < MIN_PAIR_MOTION_PX * w / 640.0:
            continue
        moving += 1
        gradient = cv2.magnitude(cv2.Sobel(ga, cv2.CV_32F, 1, 0), cv2.Sobel(ga, cv2.CV_32F, 0, 1))
        unchanged = cv2.absdiff(ga, gb) < UNCHANGED_GREY
        votes += (unchanged & (gradient > TEXTURE_GRADIENT)).astype(np.int32)
    if moving == 0:
        return None
    fixed = (votes == moving).astype(np.uint8)
    # Letters are strokes: close them into the caption's block, then drop chance specks.
    fixed = cv2.morphologyEx(fixed, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_RECT, (9, 9)))
    count, labels, stats, _ = cv2.connectedComponentsWithStats(fixed, connectivity=8)
    keep = np.zeros(count, bool)
    keep[1:] = stats[1:, cv2.CC_STAT_AREA] >= MIN_BLOB_SHARE * h * w
    overlay = keep[labels].astype(np.uint8)
    share = float(overlay.mean())
    if share == 0.0 or share > MAX_OVERLAY_SHARE:
        return None
    return cv2.dilate(overlay, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (9, 9)))
