"""Run a camera backend, then gravity/floor alignment and metric scale."""

from __future__ import annotations

import numpy as np

from ..scale import estimate_scale
from .base import CameraEstimate
from .gravity import align_to_gravity

BACKENDS = ("lite", "paper")


def estimate_camera(frames, masks=None, intrinsics=None, focal=None, depth_maps=None, backend: str = "lite",
                    reporter=None, workdir=None, start: int = 0, depth_source: str = "depth:given",
                    weights=None, device: str | None = None, lite_options=None) -> CameraEstimate:
    """frames: BGR images; masks: person masks per frame (non-zero = person) or None;
    depth_maps: {frame index: metric depth (H,W) in metres, 0 = none} for the scale, or None.
    backend "paper": TRAM's masked DROID-SLAM with `weights` (droid.pth) on `device`; lite_options:
    the lite backend's LiteOptions (None: the defaults)."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown camera backend {backend!r} (available: {', '.join(BACKENDS)})")
    if backend == "paper":
        from .droid.slam import SlamOptions
        from .droid.stage import estimate as droid_estimate

        if masks is not None:
            masks = list(masks)
        est = droid_estimate(frames, masks, weights=weights, intrinsics=intrinsics, focal=focal,
                             options=SlamOptions(device=device or "cpu"), start=start, reporter=reporter)
    else:
        from . import lite

        if masks is not None and depth_maps:
            masks = list(masks)    # read twice: by the backend and by the scale
        est = lite.estimate(frames, masks, intrinsics=intrinsics, focal=focal, options=lite_options, reporter=reporter,
                            workdir=workdir, start=start)
    est.stats["backend"] = "paper:masked-droid-slam" if backend == "paper" else "lite:colmap"
    align_to_gravity(est)
    if depth_maps and not est.static:
        apply_depth_scale(est, depth_maps, masks, depth_source)
    return est


def apply_depth_scale(est: CameraEstimate, depth_maps: dict, masks, source: str) -> None:
    """TRAM's estimator on the keyframes' sparse SLAM depths against the metric depth at those pixels."""
    samples = []
    for frame, uv, slam_depth in est.keyframe_depths:
        depth = depth_maps.get(frame)
        if depth is None:
            continue
        h, w = depth.shape
        W, H = est.image_size
        px = np.clip(np.round(uv * [w / W, h / H]).astype(int), [0, 0], [w - 1, h - 1])
        metric = depth[px[:, 1], px[:, 0]].astype(np.float64)
        human = None
        if masks is not None and masks[frame - est.start] is not None:
            m = np.asarray(masks[frame - est.start])
            sy, sx = m.shape[0] / h, m.shape[1] / w
            human = m[np.clip((px[:, 1] * sy).astype(int), 0, m.shape[0] - 1),
                      np.clip((px[:, 0] * sx).astype(int), 0, m.shape[1] - 1)] > 0
        samples.append((frame, metric, slam_depth, human))
    if not samples:
        est.warnings.append("depth was given but no keyframe has a depth map: the trajectory stays up to scale")
        return
    scale = estimate_scale(samples, source)
    # Scaling about the world origin, which lies on the floor, keeps the floor at z = 0.
    est.apply_similarity(np.eye(3), np.zeros(3), scale.scale)
    est.scale, est.scale_source = scale.scale, source
    est.stats["keyframe_scales"] = [(f, s) for f, s in scale.per_keyframe]
