"""Video metadata through OpenCV."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


class VideoError(ValueError):
    pass


@dataclass
class VideoInfo:
    path: str
    fps: float
    width: int
    height: int
    frame_count: int


def probe_video(path: str | Path) -> VideoInfo:
    import cv2

    path = Path(path)
    if not path.is_file():
        raise VideoError(f"{path}: video file not found")
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise VideoError(f"{path}: cannot be opened as a video (unsupported codec or not a video)")
        fps = float(cap.get(cv2.CAP_PROP_FPS))
        width = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        height = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        cap.release()
    if not fps > 0:
        raise VideoError(f"{path}: the video reports no frame rate")
    if width <= 0 or height <= 0:
        raise VideoError(f"{path}: the video reports no frame size")
    return VideoInfo(str(path), fps, width, height, max(count, 0))
