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
    rotation: int = 0          # degrees the file asks players to turn its frames (phone video); applied


def open_capture(path: str | Path):
    """cv2.VideoCapture with the file's rotation applied: a phone's portrait video comes upright and
    reports its upright size (OpenCV leaves the rotation to the caller otherwise)."""
    import cv2

    cap = cv2.VideoCapture(str(path))
    if cap.isOpened():
        cap.set(cv2.CAP_PROP_ORIENTATION_AUTO, 1)
    return cap


def probe_video(path: str | Path) -> VideoInfo:
    import cv2

    path = Path(path)
    if not path.is_file():
        raise VideoError(f"{path}: video file not found")
    cap = open_capture(path)
    try:
        if not cap.isOpened():
            raise VideoError(f"{path}: cannot be opened as a video (unsupported codec or not a video)")
        fps = float(cap.get(cv2.CAP_PROP_FPS))
        width = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        height = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        rotation = int(round(cap.get(cv2.CAP_PROP_ORIENTATION_META))) % 360
        rotation = rotation if rotation in (90, 180, 270) else 0     # other values: no rotation tag
    finally:
        cap.release()
    if not fps > 0:
        raise VideoError(f"{path}: the video reports no frame rate")
    if width <= 0 or height <= 0:
        raise VideoError(f"{path}: the video reports no frame size")
    return VideoInfo(str(path), fps, width, height, max(count, 0), rotation)
