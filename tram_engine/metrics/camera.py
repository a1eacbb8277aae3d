"""Camera-trajectory accuracy: ATE (Sim(3)), ATE-S (SE(3)), scale error, relative rotation error.

All functions take per-frame camera-to-world poses that are already frame-aligned (row i of the
estimate and of the ground truth are the same video frame): rotations (N,3,3) and camera centres
(N,3), in metres. This follows TRAM's camera evaluation: ATE aligns the estimate onto the ground
truth with a similarity (Umeyama with scale), ATE-S with a rigid transform only, so ATE-S keeps the
error of the estimated metric scale.
"""

from __future__ import annotations

import numpy as np

from .trajectory import align_trajectory, error_statistics

__all__ = ["ate", "ate_s", "camera_metrics", "relative_rotation_error", "scale_error_percent"]


def _positions(name: str, x) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N,3), got {a.shape}")
    return a


def _rotations(name: str, x) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 3 or a.shape[1:] != (3, 3):
        raise ValueError(f"{name} must have shape (N,3,3), got {a.shape}")
    return a


def _same_shape(name_a: str, a: np.ndarray, name_b: str, b: np.ndarray) -> None:
    if a.shape != b.shape:
        raise ValueError(f"{name_a} has shape {a.shape} but {name_b} has shape {b.shape}; they must match")


def _pair(est_t, gt_t) -> tuple[np.ndarray, np.ndarray]:
    est = _positions("est_t", est_t)
    gt = _positions("gt_t", gt_t)
    _same_shape("est_t", est, "gt_t", gt)
    return est, gt


def _aligned_ate(est: np.ndarray, gt: np.ndarray, mode: str) -> dict:
    transform = align_trajectory(est, gt, mode)
    stats = error_statistics(np.linalg.norm(transform.apply(est) - gt, axis=1))
    stats["scale"] = float(transform.s)
    return stats


def ate(est_t, gt_t) -> dict:
    """Absolute trajectory error (m) after Sim(3) alignment of est_t onto gt_t (Umeyama, with scale).

    Returns rmse, mean, median, std, min, max of the per-frame centre error and `scale`, the
    similarity scale that maps the estimate onto the ground truth.
    """
    est, gt = _pair(est_t, gt_t)
    return _aligned_ate(est, gt, "sim3")


def ate_s(est_t, gt_t) -> dict:
    """ATE-S (m): as `ate`, but the alignment is rigid (SE(3)), so a wrong metric scale counts.

    `scale` is always 1.0 here.
    """
    est, gt = _pair(est_t, gt_t)
    return _aligned_ate(est, gt, "se3")


def scale_error_percent(est_t, gt_t) -> float:
    """100 * |s - 1|, s = Umeyama Sim(3) scale mapping est_t onto gt_t (s * R @ est + t ~ gt).

    So s = gt size / estimate size: an estimate that is 0.8x the truth has s = 1.25 and a 25 %
    error; one that is 1.25x the truth has s = 0.8 and a 20 % error.
    """
    est, gt = _pair(est_t, gt_t)
    return float(100.0 * abs(align_trajectory(est, gt, "sim3").s - 1.0))


def _geodesic_deg(R: np.ndarray) -> np.ndarray:
    # atan2 form: arccos of the trace loses half the digits near 0 deg, where good estimates live.
    cos = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    w = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    sin = np.linalg.norm(w, axis=-1) / 2.0
    return np.degrees(np.arctan2(sin, cos))


def relative_rotation_error(est_R, gt_R, delta: int = 1) -> dict:
    """Relative rotation error over frame pairs (i, i+delta), i = 0..N-1-delta, in degrees.

    Per pair: geodesic angle of (gt_i^T gt_{i+d})^T (est_i^T est_{i+d}), i.e. how far the estimated
    relative motion is from the true one; independent of any global rotation. Returns mean, max.
    """
    est = _rotations("est_R", est_R)
    gt = _rotations("gt_R", gt_R)
    _same_shape("est_R", est, "gt_R", gt)
    if int(delta) != delta or delta < 1:
        raise ValueError(f"delta must be a positive integer, got {delta!r}")
    delta = int(delta)
    if len(est) <= delta:
        raise ValueError(f"relative rotation error needs more than delta={delta} frames, got {len(est)}")
    rel_est = np.swapaxes(est[:-delta], -1, -2) @ est[delta:]
    rel_gt = np.swapaxes(gt[:-delta], -1, -2) @ gt[delta:]
    angles = _geodesic_deg(np.swapaxes(rel_gt, -1, -2) @ rel_est)
    return {"mean": float(angles.mean()), "max": float(angles.max())}


def camera_metrics(est_R, est_t, gt_R, gt_t, delta: int = 1) -> dict:
    """All camera metrics in one dict: ate, ate_s (dicts as above), scale_error_pct,
    rre_deg_mean, rre_deg_max, num_frames."""
    est, gt = _pair(est_t, gt_t)
    rot_est = _rotations("est_R", est_R)
    rot_gt = _rotations("gt_R", gt_R)
    _same_shape("est_R", rot_est, "gt_R", rot_gt)
    if len(rot_est) != len(est):
        raise ValueError(f"est_R has shape {rot_est.shape} but est_t has shape {est.shape}; "
                         "they must have the same number of frames")
    sim3 = ate(est, gt)
    rre = relative_rotation_error(rot_est, rot_gt, delta)
    return {
        "ate": sim3,
        "ate_s": ate_s(est, gt),
        "scale_error_pct": float(100.0 * abs(sim3["scale"] - 1.0)),
        "rre_deg_mean": rre["mean"],
        "rre_deg_max": rre["max"],
        "num_frames": len(est),
    }
