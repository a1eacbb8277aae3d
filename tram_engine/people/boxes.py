"""Box and keypoint arithmetic shared by the people stage's detector, finders and tracker."""

import numpy as np

VISIBLE = 0.3                # landmark visibility that counts as seen


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of every box in a (N,4) with every box in b (M,4)."""
    a, b = np.atleast_2d(a), np.atleast_2d(b)
    x1 = np.maximum(a[:, None, 0], b[None, :, 0])
    y1 = np.maximum(a[:, None, 1], b[None, :, 1])
    x2 = np.minimum(a[:, None, 2], b[None, :, 2])
    y2 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    area = lambda c: np.clip(c[:, 2] - c[:, 0], 0, None) * np.clip(c[:, 3] - c[:, 1], 0, None)
    union = area(a)[:, None] + area(b)[None, :] - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-9), 0.0)


def keypoint_distance(a: np.ndarray, b: np.ndarray, height: float) -> float:
    """Median distance of the keypoints (K,3: u, v, visibility) seen in both, in body heights
    (1 where fewer than 4 are shared)."""
    both = (a[:, 2] > VISIBLE) & (b[:, 2] > VISIBLE)
    if both.sum() < 4:
        return 1.0
    return float(np.median(np.linalg.norm(a[both, :2] - b[both, :2], axis=1)) / max(height, 1.0))
