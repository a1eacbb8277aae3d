"""Depth stage: metric depth on keyframes for TRAM's scale (ZoeD_N, or any DepthBackend)."""

from .base import DepthBackend, keyframe_depth_maps

__all__ = ["DepthBackend", "keyframe_depth_maps"]
