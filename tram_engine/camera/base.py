"""The camera stage's interface: what every backend returns."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..conventions import intrinsics_per_frame


@dataclass
class CameraEstimate:
    """Per-frame camera-to-world poses (OpenCV axes) for frames [start, end) of the input.

    Before `align_to_gravity` the world is the backend's own (COLMAP's or the SLAM's first camera),
    and before scaling it is up to scale (scale_source 'none').
    """

    R: np.ndarray                      # (F,3,3)
    t: np.ndarray                      # (F,3) camera centres
    intrinsics: np.ndarray             # (4,) fx, fy, cx, cy in source pixels
    valid: np.ndarray                  # (F,) bool: False = interpolated / held, not measured
    start: int = 0
    image_size: tuple = (0, 0)         # (W, H) of the source frames
    static: bool = False
    focal_source: str = "unknown"
    keyframes: list = field(default_factory=list)        # frame indices mapped by the backend
    points: np.ndarray | None = None                     # (N,3) sparse scene points in the same world
    # Per keyframe: (frame index, pixel uv (n,2) in source pixels, depth along the camera axis (n,))
    keyframe_depths: list = field(default_factory=list)
    scale: float = 1.0
    scale_source: str = "none"
    gravity_aligned: bool = False
    warnings: list = field(default_factory=list)
    stats: dict = field(default_factory=dict)            # timings, counts, reprojection error
    focal_scale: np.ndarray | None = None                # (F,) each frame's focal over intrinsics' (a zoom)

    def intrinsics_at(self, rows) -> np.ndarray:
        """(M,4) fx, fy, cx, cy of the camera rows `rows` (frame index - start)."""
        return intrinsics_per_frame(self.intrinsics, self.focal_scale, rows)

    @property
    def num_frames(self) -> int:
        return len(self.t)

    def apply_similarity(self, R: np.ndarray, t: np.ndarray, s: float) -> None:
        """World change x -> s R x + t, in place (poses, points)."""
        self.R = np.einsum("ij,fjk->fik", R, self.R)
        self.t = s * self.t @ R.T + t
        if self.points is not None:
            self.points = s * self.points @ R.T + t
        self.keyframe_depths = [(f, uv, d * s) for f, uv, d in self.keyframe_depths]
