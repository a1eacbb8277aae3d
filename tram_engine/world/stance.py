"""Which feet are planted, from the picture.

A monocular body's feet jitter in 3D: on a real basketball clip a player dribbling on the spot had
ankles moving 1 m/s relative to the pelvis, frame to frame, so speed in 3D cannot say which foot is
planted. The pose model's 2D keypoints are steadier: a planted foot's ankle and toe stay on one
spot of the floor, which the camera, moving or not, sees as one fixed world point. So a foot is in
stance where its keypoints stay on the floor point they were on (the ray through the keypoint met
with the floor), and the body's lower foot. (tram_engine.world.foot_hold then holds it there.)
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d

from ..conventions import project_points
from ..skeleton import ABOVE_SOLE, frame_runs
from .contacts import foot_contacts, sole_heights
from .foot_hold import LEGS, true_spans

# On rendered scenes (walk-along, static, orbit) these found the planted feet with precision 0.52-0.74 and
# recall 0.30-0.70 (3D speed alone: 0.66-0.71, 0.23-0.36); pose keypoints of small people jitter by pixels.
STILL_BODY_HEIGHTS_PER_S = 0.35   # a planted foot's keypoints drift less than this off their floor point
STANCE_WINDOW_S = 1.0 / 6.0       # the drift is measured across this span
KEYPOINT_SMOOTHING_S = 0.05       # the keypoints are smoothed over about this (a Gaussian's sigma) first
STANCE_LOW_M = 0.10               # a stance foot's sole is at most this far above the other foot's
MIN_STANCE_FRAMES = 3
VISIBLE = 0.5


def floor_points(uv: np.ndarray, R_wc: np.ndarray, C: np.ndarray, intrinsics, height: float) -> np.ndarray:
    """(M,3) where the camera ray through each pixel uv (M,2) meets the plane z = height; NaN where it
    does not meet it in front of the camera. intrinsics (4,) or (M,4) per frame."""
    fx, fy, cx, cy = np.broadcast_to(np.asarray(intrinsics, dtype=np.float64), (len(uv), 4)).T
    rays = np.stack([(uv[:, 0] - cx) / fx, (uv[:, 1] - cy) / fy, np.ones(len(uv))], axis=1)
    d = np.einsum("mij,mj->mi", R_wc, rays)
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = (height - C[:, 2]) / d[:, 2]
    out = C + lam[:, None] * d
    out[~(lam > 0)] = np.nan
    return out


def foot_drift(person, keypoints, R_wc: np.ndarray, C: np.ndarray, intrinsics, fps: float) -> np.ndarray:
    """(M,2) per person frame, left and right: how far the foot's keypoints move off the floor point
    they were on, in the body's heights in the picture per second (NaN where the ankle is unseen).

    The floor point is where the ray through the keypoint meets the floor; the drift is the distance
    between the keypoint and that point as the camera sees it STANCE_WINDOW_S later (or earlier,
    whichever is less, so a stance's first and last frames count); the worse of ankle and toe counts.
    """
    frames = np.asarray(person.frames)
    where = {int(f): k for k, f in enumerate(keypoints.frames)}
    rows = np.array([where.get(int(f), -1) for f in frames])
    have = rows >= 0
    columns = {j: list(keypoints.joints).index(j) for j in (7, 8, 10, 11) if j in keypoints.joints}
    uv_all = np.full((len(frames), len(keypoints.joints), 2), np.nan)
    vis_all = np.zeros((len(frames), len(keypoints.joints)))
    uv_all[have], vis_all[have] = keypoints.uv[rows[have]], keypoints.visibility[rows[have]]
    seen = vis_all > VISIBLE
    body_px = np.array([np.ptp(u[s, 1]) if s.sum() >= 2 else np.nan for u, s in zip(uv_all, seen)])
    span = max(1, int(round(STANCE_WINDOW_S * fps)))
    intrinsics = np.asarray(intrinsics, dtype=np.float64)
    per_frame = intrinsics.ndim == 2
    drift = np.full((len(frames), 2), np.nan)
    for side, (_, _, ankle, toe) in enumerate(LEGS):
        if ankle not in columns:
            continue
        per_joint = []
        for joint in (ankle, toe):
            d = np.full(len(frames), np.nan)
            if joint in columns:
                c = columns[joint]
                uv = _smoothed(np.where(seen[:, c, None], uv_all[:, c], np.nan), frames, KEYPOINT_SMOOTHING_S * fps)
                ground = floor_points(uv, R_wc, C, intrinsics, ABOVE_SOLE[joint])
                for run in frame_runs(frames):
                    n = run.stop - run.start
                    i = np.arange(n)
                    ways = []
                    for a, b in ((np.maximum(i - span, 0), i), (i, np.minimum(i + span, n - 1))):
                        seen_then = project_points(ground[run][a][:, None], R_wc[run][b], C[run][b],
                                                   intrinsics[run][b] if per_frame else intrinsics)[:, 0]
                        px = np.linalg.norm(seen_then - uv[run][b], axis=1)
                        with np.errstate(invalid="ignore", divide="ignore"):
                            ways.append(np.where(b > a, px / np.maximum(body_px[run], 1.0) * fps / (b - a), np.nan))
                    d[run] = np.fmin(*ways)
            per_joint.append(d)
        # The ankle must be seen; the toe, where seen, can only make the drift worse.
        drift[:, side] = np.where(np.isnan(per_joint[0]), np.nan, np.fmax(*per_joint))
    return drift


def planted_feet(person, keypoints, R_wc: np.ndarray, C: np.ndarray, intrinsics, fps: float) -> np.ndarray:
    """(M,2) bool per person frame, left and right: the foot is planted, for MIN_STANCE_FRAMES frames
    at least, by either cue: the picture's (its keypoints stay on their floor point, foot_drift, and
    it is the body's lower foot or level with it) or the body's own (low and slow in 3D,
    tram_engine.world.contacts.foot_contacts, which holds where the body's depth is steady).

    keypoints: tram_engine.metrics.plausibility.Keypoints2D of this person (ankle and toe columns
    used). R_wc, C: the camera pose of each of the person's frames, in the world whose floor is z = 0.
    """
    frames = np.asarray(person.frames)
    drift = foot_drift(person, keypoints, R_wc, C, intrinsics, fps)
    soles = sole_heights(person.joints_world)
    low = soles - soles.min(axis=1, keepdims=True) <= STANCE_LOW_M
    planted = (drift < STILL_BODY_HEIGHTS_PER_S) & low | foot_contacts(person.joints_world, frames, fps)
    for side in range(2):
        for run in frame_runs(frames):
            for start, stop in true_spans(planted[run, side]):
                if stop - start < MIN_STANCE_FRAMES:
                    planted[run.start + start:run.start + stop, side] = False
    return planted


def _smoothed(uv: np.ndarray, frames: np.ndarray, sigma: float) -> np.ndarray:
    """(M,2) keypoint track smoothed along time within runs of frames (unseen frames bridged for the
    filter, and left unseen)."""
    out = uv.copy()
    for run in frame_runs(frames):
        seg = uv[run]
        ok = np.isfinite(seg[:, 0])
        if ok.sum() < 3:
            continue
        t = np.arange(len(seg))
        filled = np.column_stack([np.interp(t, t[ok], seg[ok, k]) for k in range(2)])
        smooth = gaussian_filter1d(filled, sigma, axis=0, mode="nearest")
        smooth[~ok] = np.nan
        out[run] = smooth
    return out
