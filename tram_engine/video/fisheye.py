"""Fisheye footage (action cameras): the equidistant lens model, frames undistorted to a pinhole
picture, and the lens's focal length measured from the picture's straight lines.

Every later stage assumes a pinhole camera. Through a fisheye lens straight lines bend, more the
farther they are from the centre, so a floor seen through it is not a plane: on the fisheye boxing
clip a pinhole camera carried a handheld camera at metres a second and left the boxers' feet sliding.
An equidistant fisheye puts a ray at angle theta from the axis at radius f * theta; its pinhole
picture, with the same focal and centre, puts it at f * tan(theta). The focal is the one number to
know: it is measured as the one under which edges that are nearly straight somewhere become
straightest (the plumb-line idea), on a few frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

WORK_LONG_SIDE = 640            # frames are measured at most this large
PIECE_FRACTION = 0.16           # edge pieces this long (of the long side) are judged for straightness
STRAIGHT = 0.02                 # a piece this straight (rms off its line / rms along it) under some focal is a line
OFF_CENTRE = 0.25               # pieces nearer the centre than this (of the long side) hardly bend: not judged
MIN_PIECES = 30
# The median piece must get this much straighter than in the picture as it is for the footage to be
# called fisheye: 0.59-0.64 left for a 300 px fisheye at 640 px (made from three pinhole clips), 0.58 on
# the fisheye boxing clip; 0.79-1.0 on the nine pinhole clips of people in ../shared/data and two renders
# (mmpose_demo's 0.56 rests on 10 pieces, under MIN_PIECES).
FISHEYE_RATIO = 0.7
MAX_THETA = 1.45                # rays farther off the axis (83 degrees) have no useful pinhole picture


@dataclass(frozen=True)
class FisheyeLens:
    """Equidistant fisheye: a ray theta off the axis lands at radius focal * theta from the centre (pixels)."""

    focal: float
    centre: tuple

    def to_pinhole(self, uv: np.ndarray) -> np.ndarray:
        """Fisheye pixels -> pixels of the pinhole picture with the same focal and centre (NaN beyond MAX_THETA)."""
        uv = np.asarray(uv, dtype=np.float64)
        d = uv - np.asarray(self.centre, dtype=np.float64)
        r = np.linalg.norm(d, axis=-1, keepdims=True)
        theta = r / self.focal
        with np.errstate(invalid="ignore", divide="ignore"):
            gain = np.where(r > 0, self.focal * np.tan(np.minimum(theta, MAX_THETA)) / r, 1.0)
        out = np.asarray(self.centre) + d * gain
        out[(theta > MAX_THETA)[..., 0]] = np.nan
        return out

    def to_fisheye(self, uv: np.ndarray) -> np.ndarray:
        """Pinhole pixels -> fisheye pixels (the inverse of to_pinhole)."""
        uv = np.asarray(uv, dtype=np.float64)
        d = uv - np.asarray(self.centre, dtype=np.float64)
        r = np.linalg.norm(d, axis=-1, keepdims=True)
        with np.errstate(invalid="ignore", divide="ignore"):
            gain = np.where(r > 0, self.focal * np.arctan(r / self.focal) / r, 1.0)
        return np.asarray(self.centre) + d * gain

    def undistort_maps(self, size: tuple) -> tuple[np.ndarray, np.ndarray]:
        """cv2.remap maps that make the pinhole picture (same size, focal and centre) of a fisheye frame."""
        W, H = size
        u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
        src = self.to_fisheye(np.stack([u, v], -1))
        return src[..., 0].astype(np.float32), src[..., 1].astype(np.float32)


@dataclass
class PlumbLine:
    focal: float | None      # the focal (source pixels) under which the edges are straightest; None: pinhole
    ratio: float             # median piece's bend there over its bend in the picture as it is (1: no gain)
    pieces: int              # edge pieces judged

    @property
    def fisheye_like(self) -> bool:
        return self.focal is not None and self.pieces >= MIN_PIECES and self.ratio <= FISHEYE_RATIO


def _edge_pieces(gray: np.ndarray) -> list[np.ndarray]:
    import cv2

    length = max(20, int(round(PIECE_FRACTION * max(gray.shape))))
    contours, _ = cv2.findContours(cv2.Canny(gray, 60, 150), cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    out = []
    for c in contours:
        c = c[:, 0, :].astype(np.float64)
        c = c[: len(c) // 2]          # a contour runs along a thin edge and back: one side is the edge
        out += [c[s:s + length] for s in range(0, len(c) - length + 1, length // 2)]
    return out


def _bend(points: np.ndarray) -> float:
    """rms distance off the best line over rms extent along it (scale-free)."""
    q = points - points.mean(0)
    small, large = np.linalg.eigvalsh(q.T @ q / len(q))
    return float(np.sqrt(max(small, 0.0) / max(large, 1e-12)))


def _bends(pieces: list[np.ndarray], focals, centre) -> np.ndarray:
    """(pieces, focals) bend of each piece in the pinhole picture of each focal (None: as it is)."""
    out = np.full((len(pieces), len(focals)), np.inf)
    for j, f in enumerate(focals):
        lens = None if f is None else FisheyeLens(float(f), tuple(centre))
        for i, p in enumerate(pieces):
            q = p if lens is None else lens.to_pinhole(p)
            if np.isfinite(q).all():
                out[i, j] = _bend(q)
    return out


def measure_fisheye(frames: list[np.ndarray]) -> PlumbLine:
    """The equidistant focal that straightens the frames' edges best (BGR frames, a few spread
    through the clip), with the centre at the picture's centre."""
    import cv2

    if not frames:
        return PlumbLine(None, 1.0, 0)
    H, W = frames[0].shape[:2]
    scale = min(1.0, WORK_LONG_SIDE / max(W, H))
    pieces = []
    for img in frames:
        small = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA) if scale < 1 else img
        pieces += _edge_pieces(cv2.cvtColor(small, cv2.COLOR_BGR2GRAY))
    long_side = max(W, H) * scale
    centre = np.array([W, H], dtype=np.float64) * scale / 2
    pieces = [p for p in pieces if np.linalg.norm(p.mean(0) - centre) > OFF_CENTRE * long_side]
    coarse = [None, *np.geomspace(3.0, 0.45, 16) * long_side]
    bends = _bends(pieces, coarse, centre)
    lines = bends.min(axis=1) < STRAIGHT if len(pieces) else np.zeros(0, bool)
    if lines.sum() == 0:
        return PlumbLine(None, 1.0, 0)
    pieces = [p for p, keep in zip(pieces, lines) if keep]
    median = np.median(bends[lines], axis=0)
    best = int(np.argmin(median))
    if best == 0:
        return PlumbLine(None, 1.0, len(pieces))
    # A finer look between the coarse neighbours of the best focal.
    lo, hi = coarse[best + 1] if best + 1 < len(coarse) else coarse[best], coarse[best - 1] or coarse[best]
    fine = list(np.geomspace(hi, lo, 9))
    fine_median = np.median(_bends(pieces, fine, centre), axis=0)
    k = int(np.argmin(fine_median))
    return PlumbLine(float(fine[k] / scale), float(fine_median[k] / median[0]), len(pieces))


def sample_frames(source, start: int, end: int, count: int = 5) -> list[np.ndarray]:
    """`count` frames spread over [start, end) of a tram_engine.video FrameSource, as decoded; a frame
    that does not decode is left out (a container's frame count can overstate what it holds)."""
    from .probe import VideoError

    out = []
    for i in sorted(set(np.linspace(start, end - 1, count).round().astype(int).tolist())):
        try:
            out += [img for _, img in source.frames(i, i + 1)]
        except VideoError:
            continue
    return out


def lens_of(result) -> FisheyeLens | None:
    """The fisheye a tram_engine.contract Result's frames were undistorted for, or None."""
    lens = result.extra.get("lens") if isinstance(result.extra, dict) else None
    if not isinstance(lens, dict) or lens.get("model") != "fisheye-equidistant":
        return None
    return FisheyeLens(float(lens["focal_px"]), (result.source.width / 2, result.source.height / 2))


def write_pinhole_video(source, start: int, end: int, path) -> None:
    """Frames [start, end) of a FrameSource with a lens, as undistorted, to an MPEG-4 file (written
    aside and moved into place, so a failed run leaves no partial file)."""
    import os

    import cv2

    path = str(path)
    partial = path + ".partial.mp4"
    writer = cv2.VideoWriter(partial, cv2.VideoWriter_fourcc(*"mp4v"), float(source.fps or 30.0),
                             (source.width, source.height))
    if not writer.isOpened():
        raise OSError(f"{path}: OpenCV cannot write an MPEG-4 video here")
    try:
        for _, img in source.frames(start, end):
            writer.write(img)
    finally:
        writer.release()
    os.replace(partial, path)
