"""Scale stage: metric scale for the up-to-scale camera (TRAM's robust depth alignment, or people)."""

from .estimator import ScaleEstimate, estimate_scale, gmof, keyframe_scale

__all__ = ["ScaleEstimate", "estimate_scale", "gmof", "keyframe_scale"]
