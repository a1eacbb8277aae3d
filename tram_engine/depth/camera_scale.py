"""Metric scale for an up-to-scale camera from a depth backend, as TRAM does it (tram-facts.md 1.7):
keyframes stretched to the SLAM image size, metric depth predicted in batches, TRAM's estimator
against the SLAM keyframe depths (the camera pipeline's apply_depth_scale)."""

from __future__ import annotations

from ..camera.base import CameraEstimate
from ..camera.droid.stage import slam_size
from ..camera.pipeline import apply_depth_scale
from .base import DepthBackend, keyframe_depth_maps


def slam_image_size(width: int, height: int) -> tuple[int, int]:
    """(W, H) of TRAM's DROID input, where its depth runs too: any 16:9 video gives 584x328."""
    _, _, H, W = slam_size(height, width)
    return W, H


def scale_camera_from_depth(est: CameraEstimate, frames, masks, backend: DepthBackend,
                            size: tuple[int, int] | None = None, batch_size: int = 4) -> dict:
    """Scales `est` in place; returns the keyframe depth maps. frames: (frame index, BGR image)
    pairs covering the keyframes (a video reader's stream will do); masks as for estimate_camera.
    Records the depth model and the size it ran at in est.stats; the per-keyframe scales are in
    est.stats['keyframe_scales']."""
    size = size or slam_image_size(*est.image_size)
    keyframes = [frame for frame, _, _ in est.keyframe_depths]
    maps = keyframe_depth_maps(backend, frames, keyframes, size, batch_size=batch_size)
    apply_depth_scale(est, maps, masks, f"depth:{backend.name}")
    est.stats["depth_model"] = backend.name
    est.stats["depth_size"] = list(size)
    return maps
