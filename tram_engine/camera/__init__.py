"""Camera stage: per-frame camera-to-world poses from the background only (person pixels masked).

Backends: `lite` (COLMAP SfM + tracked PnP, CPU, no downloads). `estimate_camera` runs one,
aligns the result with gravity and the floor, and applies a metric scale when depth is given.
"""

from .base import CameraEstimate
from .pipeline import BACKENDS, estimate_camera

__all__ = ["CameraEstimate", "BACKENDS", "estimate_camera"]
