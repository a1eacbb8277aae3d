"""Video stage: reading frames and metadata (fps is always read from the file, never assumed)."""

from .probe import VideoError, VideoInfo, probe_video
from .reader import FRAME_MODES, FrameSource, jpeg_round_trip, open_frames

__all__ = ["VideoInfo", "VideoError", "probe_video", "FrameSource", "open_frames", "FRAME_MODES", "jpeg_round_trip"]
