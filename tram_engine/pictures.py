"""One picture of a result: frames with every person's skeleton drawn through the camera, and a top
view of the camera path and the root paths with a metre scale. The quickest way to see a wrong
person or a flying camera."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from .conventions import project_points
from .skeleton import SMPL_PARENTS

THUMB_WIDTH = 360
COLUMNS = 4
# BGR, one per person (cycled); the camera is white in the top view.
COLOURS = [(60, 180, 255), (90, 220, 90), (255, 140, 60), (200, 90, 230), (60, 230, 230), (120, 120, 255),
           (230, 200, 90), (160, 255, 160)]


def _colour(k: int) -> tuple:
    return COLOURS[k % len(COLOURS)]


def _pick_frames(result, count: int) -> list[int]:
    start, end = result.source.frame_range
    return sorted({int(round(v)) for v in np.linspace(start, end - 1, count)})


def _draw_people(image: np.ndarray, result, frame: int, scale: float) -> None:
    cam = result.camera
    row = frame - result.source.frame_range[0]
    for k, person in enumerate(result.people):
        hit = np.flatnonzero(np.asarray(person.frames) == frame)
        if not len(hit):
            continue
        joints = person.joints_world[hit[0]]
        depth = (joints - cam.t[row]) @ cam.R[row][:, 2]
        if (depth <= 0.05).any():
            continue
        uv = project_points(joints[None], cam.R[row][None], cam.t[row][None], cam.intrinsics_at([row]))[0] * scale
        colour = _colour(k)
        for j, parent in enumerate(SMPL_PARENTS):
            if parent >= 0:
                cv2.line(image, tuple(np.round(uv[parent]).astype(int)), tuple(np.round(uv[j]).astype(int)), colour,
                         2, cv2.LINE_AA)
        head = np.round(uv[15]).astype(int)
        cv2.putText(image, person.name or f"person {person.track_id}", (head[0] + 4, head[1] - 6),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.45, colour, 1, cv2.LINE_AA)


def _top_view(result, size: tuple) -> np.ndarray:
    """World x-y seen from above, +y up in the picture, a 1 m bar and a grid at a round step."""
    W, H = size
    image = np.full((H, W, 3), 32, np.uint8)
    paths = [("camera", result.camera.t[:, :2], (235, 235, 235))]
    paths += [(p.name or f"person {p.track_id}", p.joints_world[:, 0, :2], _colour(k))
              for k, p in enumerate(result.people) if len(p.frames)]
    points = np.concatenate([xy for _, xy, _ in paths])
    points = points[np.isfinite(points).all(axis=1)]
    lo, hi = points.min(0), points.max(0)
    span = max(float((hi - lo).max()), 1.0) * 1.15
    centre = 0.5 * (lo + hi)
    px_per_m = (min(W, H) - 40) / span

    def to_px(xy):
        return np.stack([W / 2 + (xy[:, 0] - centre[0]) * px_per_m, H / 2 - (xy[:, 1] - centre[1]) * px_per_m], 1)

    step = 10.0 ** np.floor(np.log10(span / 2))
    for value in np.arange(np.floor((centre[0] - span) / step) * step, centre[0] + span, step):
        x = int(round(W / 2 + (value - centre[0]) * px_per_m))
        cv2.line(image, (x, 0), (x, H), (55, 55, 55), 1)
    for value in np.arange(np.floor((centre[1] - span) / step) * step, centre[1] + span, step):
        y = int(round(H / 2 - (value - centre[1]) * px_per_m))
        cv2.line(image, (0, y), (W, y), (55, 55, 55), 1)
    for label, xy, colour in paths:
        px = np.round(to_px(xy)).astype(np.int32)
        cv2.polylines(image, [px.reshape(-1, 1, 2)], False, colour, 2, cv2.LINE_AA)
        cv2.circle(image, tuple(px[0]), 4, colour, -1)
    bar = int(round(px_per_m))
    cv2.line(image, (20, H - 20), (20 + bar, H - 20), (255, 255, 255), 3)
    cv2.putText(image, "1 m", (20, H - 28), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    cv2.putText(image, f"top view, grid {step:g} m (dot = start)", (10, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                (255, 255, 255), 1, cv2.LINE_AA)
    y = 42
    for label, _, colour in paths:
        cv2.putText(image, label, (10, y), cv2.FONT_HERSHEY_SIMPLEX, 0.45, colour, 1, cv2.LINE_AA)
        y += 18
    return image


def contact_sheet(result, path: str | Path, count: int = 8, video: str | Path | None = None) -> Path:
    """Writes the picture (PNG) and returns its path; frames come from the result's video (or video)."""
    from dataclasses import replace

    from .video import open_frames
    from .video.fisheye import lens_of

    wanted = _pick_frames(result, count)
    source = open_frames(video or result.source.video)
    source = replace(source, lens=lens_of(result))     # a fisheye's frames as the people were fitted to them
    scale = THUMB_WIDTH / result.source.width
    size = (THUMB_WIDTH, int(round(result.source.height * scale)))
    thumbs = {}
    for index, image in source.frames(wanted[0], wanted[-1] + 1):
        if index in wanted:
            thumb = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
            _draw_people(thumb, result, index, scale)
            cv2.putText(thumb, f"frame {index}", (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 2,
                        cv2.LINE_AA)
            thumbs[index] = thumb
    blank = np.zeros((size[1], size[0], 3), np.uint8)
    cells = [thumbs.get(i, blank) for i in wanted]
    cells += [blank] * (-len(cells) % COLUMNS)
    grid = np.vstack([np.hstack(cells[r:r + COLUMNS]) for r in range(0, len(cells), COLUMNS)])
    top = _top_view(result, (grid.shape[0], grid.shape[0]))
    sheet = np.hstack([grid, top])
    path = Path(path)
    if not cv2.imwrite(str(path), sheet):
        raise OSError(f"{path}: could not write the picture")
    return path
