"""Stream frames from a video file or a folder of images, one at a time (memory stays bounded)."""

from __future__ import annotations

import fnmatch
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np

from .probe import VideoError, open_capture, probe_video

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff")
# "decoded": the frames as decoded; "tram": every frame written to JPEG and read back, as TRAM's
# demo extracts its frames (cv2.imwrite to images/NNNN.jpg at OpenCV's default quality, then imread)
FRAME_MODES = ("decoded", "tram")
TRAM_JPEG_QUALITY = 95


def jpeg_round_trip(image: np.ndarray, quality: int = TRAM_JPEG_QUALITY) -> np.ndarray:
    """The BGR image as OpenCV writes it to JPEG at `quality` and reads it back."""
    import cv2

    ok, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise VideoError(f"a {image.shape} frame could not be encoded as JPEG")
    return cv2.imdecode(data, cv2.IMREAD_COLOR)


@dataclass
class FrameSource:
    path: str
    fps: float | None          # None for a folder without a given rate
    width: int
    height: int
    frame_count: int
    names: list[str]           # per-frame file names (for masks / depth lookups)
    is_video: bool
    files: list | None = None  # folder sources: the frame files, in order
    warnings: list = field(default_factory=list)
    mode: str = "decoded"      # one of FRAME_MODES
    lens: object = None        # a tram_engine.video.fisheye.FisheyeLens: frames come as its pinhole picture
    _maps: tuple | None = field(default=None, init=False, repr=False, compare=False)   # for `lens`, made on first use

    def frames(self, start: int = 0, end: int | None = None, step: int = 1) -> Iterator[tuple[int, np.ndarray]]:
        """(index, BGR uint8 image) for index in [start, end) with the given step; with mode "tram"
        each image has been through TRAM's JPEG round trip; with a lens, undistorted after."""
        frames = self._decoded(start, end, step)
        if self.mode == "tram":
            frames = ((i, jpeg_round_trip(img)) for i, img in frames)
        if self.lens is not None:
            frames = ((i, self._undistort(img)) for i, img in frames)
        return frames

    def _undistort(self, image: np.ndarray) -> np.ndarray:
        import cv2

        if self._maps is None:
            self._maps = self.lens.undistort_maps((self.width, self.height))
        return cv2.remap(image, *self._maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)

    def _decoded(self, start: int, end: int | None, step: int) -> Iterator[tuple[int, np.ndarray]]:
        import cv2

        end = self.frame_count if end is None else min(end, self.frame_count)
        if not self.is_video:
            files = self.files
            for i in range(start, end, step):
                img = cv2.imread(str(files[i]), cv2.IMREAD_COLOR)
                if img is None:
                    raise VideoError(f"{files[i]}: cannot be read as an image")
                if (img.shape[1], img.shape[0]) != (self.width, self.height):
                    raise VideoError(f"{files[i]}: the frame is {img.shape[1]}x{img.shape[0]}, the folder's first "
                                     f"frame {self.width}x{self.height} (every frame must be the same size)")
                yield i, img
            return
        cap = open_capture(self.path)
        try:
            if start:
                cap.set(cv2.CAP_PROP_POS_FRAMES, start)
            i = start
            while i < end:
                ok, img = cap.read()
                if not ok:
                    if i == start:
                        raise VideoError(f"{self.path}: no frame could be decoded at index {start}")
                    break
                if (i - start) % step == 0:
                    yield i, img
                i += 1
        finally:
            cap.release()


def _folder_files(folder: Path, pattern: str | None) -> list[Path]:
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if pattern:
        files = [p for p in files if fnmatch.fnmatch(p.name, pattern)]
    return files


def _numbering_gaps(folder: Path, files: list[Path]) -> list[str]:
    """A warning when the frame numbers in the file names skip unevenly (frames missing): the
    frames are still taken in order, and masks and depth still match them by name."""
    numbers = []
    for p in files:
        found = re.findall(r"\d+", p.stem)
        if not found:
            return []
        numbers.append(int(found[-1]))
    steps = np.diff(numbers)
    if len(steps) == 0 or (steps == steps[0]).all() and steps[0] > 0:
        return []
    usual = int(np.median(steps))
    jumps = [(a, b) for a, b, d in zip(numbers, numbers[1:], steps) if d != usual]
    listed = ", ".join(f"{a} to {b}" for a, b in jumps[:5]) + (" ..." if len(jumps) > 5 else "")
    return [f"{folder}: the frame numbering skips ({listed}; usually +{usual}): frames may be missing, and "
            "times assume evenly spaced frames"]


def open_frames(path: str | Path, fps: float | None = None, pattern: str | None = None,
                mode: str = "decoded") -> FrameSource:
    """A video file or a folder of frames sorted by name (optionally filtered by a glob pattern);
    mode "tram" hands out every frame after TRAM's JPEG round trip (quality 95)."""
    import cv2

    if mode not in FRAME_MODES:
        raise ValueError(f"frames must be one of {', '.join(FRAME_MODES)}, not {mode!r}")
    path = Path(path)
    if path.is_dir():
        files = _folder_files(path, pattern)
        if not files:
            raise VideoError(f"{path}: no image frames found" + (f" matching {pattern!r}" if pattern else ""))
        first = cv2.imread(str(files[0]), cv2.IMREAD_COLOR)
        if first is None:
            raise VideoError(f"{files[0]}: cannot be read as an image")
        return FrameSource(str(path), fps, first.shape[1], first.shape[0], len(files), [p.name for p in files],
                           False, files, _numbering_gaps(path, files), mode)
    info = probe_video(path)
    if info.frame_count <= 0:
        raise VideoError(f"{path}: the video has no frames")
    return FrameSource(str(path), fps or info.fps, info.width, info.height, info.frame_count,
                       [f"{i:06d}" for i in range(info.frame_count)], True, mode=mode)
