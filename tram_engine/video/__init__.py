"""Video stage: reading frames and metadata (fps is always read from the file, never assumed)."""

from .probe import VideoInfo, VideoError, probe_video

__all__ = ["VideoInfo", "VideoError", "probe_video"]
