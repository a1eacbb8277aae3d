"""Metric scale from people, for when no depth network is installed (the scale stage's second source).

The body is metric (BlazePose world landmarks, or the user's height), the SfM camera is not. Two
constraints tie them together: feet touch one floor plane, and a planted foot does not slide.
  floor:   for each frame, the lowest sole (foot joint height less its height above the sole) lies
           on the floor: (R f)_z + s C_z = 0, so s = -(R f)_z / C_z (needs the SfM floor, C_z > 0);
  sliding: a foot joint in contact over consecutive frames stays put: s dC = -d(R f) (horizontal).
The median of the per-frame floor estimates (every person's frames pooled) is used when the SfM floor
was found; the sliding estimate (every person's planted pairs pooled) otherwise, and as a cross-check.
"""

from __future__ import annotations

import numpy as np

from ..scale import ScaleEstimate
from ..skeleton import ABOVE_SOLE

FOOT_JOINTS = tuple(ABOVE_SOLE)
ABOVE_SOLE_M = np.array([ABOVE_SOLE[j] for j in FOOT_JOINTS])


def _lowest_sole(foot_world_rot: np.ndarray):
    """foot_world_rot (M,4,3): R @ f per foot joint -> (index of the lowest sole per frame, its height)."""
    soles = foot_world_rot[:, :, 2] - ABOVE_SOLE_M
    idx = np.argmin(soles, axis=1)
    return idx, soles[np.arange(len(soles)), idx]


def scale_from_people(views: list[tuple], floor_known: bool):
    """views: per person (cam_R, cam_C, joints_cam), the camera pose of each of that body's frames
    (M,3,3), (M,3) and its metric joints (M,24,3). Every person's frames and planted-foot pairs are
    pooled before the median: one person's feet, misread by the pose model, then cannot decide the
    scale (two boxers' sliding cues read 0.16 and 0.63). Returns (ScaleEstimate, diagnostics dict)."""
    floor_samples, sliding_samples = [], []
    for cam_R, cam_C, joints_cam in views:
        foot = np.einsum("mij,mkj->mki", cam_R, joints_cam[:, FOOT_JOINTS])
        idx, sole = _lowest_sole(foot)
        if floor_known:
            ok = cam_C[:, 2] > 1e-6
            per_frame = -sole[ok] / cam_C[ok, 2]
            floor_samples.append(per_frame[per_frame > 0])
        pairs = _sliding_pairs(foot, idx, cam_C)
        if pairs is not None:
            sliding_samples.append(pairs)
    diag = {}
    floor_scale = None
    per_frame = np.concatenate(floor_samples) if floor_samples else np.zeros(0)
    if len(per_frame) >= 5:
        floor_scale = float(np.median(per_frame))
        diag["floor_scale"] = floor_scale
        diag["floor_scale_iqr"] = [float(np.percentile(per_frame, 25)), float(np.percentile(per_frame, 75))]
    per_pair = np.concatenate(sliding_samples) if sliding_samples else np.zeros(0)
    slide_scale = float(np.median(per_pair)) if len(per_pair) >= 5 else None
    if slide_scale is not None:
        diag["sliding_scale"] = slide_scale
    diag["people_pooled"] = len(views)
    scale = floor_scale if floor_scale is not None else slide_scale
    if scale is None:
        return None, diag
    source = "people:floor" if floor_scale is not None else "people:foot-sliding"
    return ScaleEstimate(scale, source, []), diag


def _sliding_pairs(foot: np.ndarray, idx: np.ndarray, cam_C: np.ndarray) -> np.ndarray | None:
    """Per consecutive pair of frames with the same lowest foot joint: the scale that holds it still."""
    same = idx[1:] == idx[:-1]
    k = idx[:-1][same]
    i = np.flatnonzero(same)
    if len(i) < 5:
        return None
    df = foot[i + 1, k, :2] - foot[i, k, :2]
    dC = cam_C[i + 1, :2] - cam_C[i, :2]
    # Only pairs where the camera moved carry the constraint: the quarter with the least motion is left out.
    motion = np.sum(dC * dC, axis=1)
    keep = motion > np.percentile(motion, 25)
    if keep.sum() < 5 or motion[keep].mean() < 1e-12:
        return None
    per_pair = -np.sum(dC[keep] * df[keep], axis=1) / motion[keep]
    return per_pair[per_pair > 0]
