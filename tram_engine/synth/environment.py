"""The environment of a synthetic scene: a walled, textured yard with boxes (numpy).

Textures are seeded and tileable (they repeat seamlessly): multi-octave value noise, tiles or
bricks, stains and blobs, checkerboard patches and rows of glyph-like marks, so that corner and SIFT
detectors and optical flow find plenty of texture at every scale. Props keep clear of the people's
paths, of the camera path and of the lines of sight from the camera to the people, so nothing
static hides a person.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

GROUND_TILE_M, GROUND_PX = 8.0, 2048
WALL_TILE_M, WALL_PX = 4.0, 1024
CRATE_TILE_M, CRATE_PX = 1.2, 512
CRATE_TEXTURES = 4
WALL_MARGIN_M = 3.0


@dataclass(frozen=True)
class Box:
    """An upright box: centre (x, y, z), size (sx, sy, sz) before the yaw about +Z."""

    centre: tuple
    size: tuple
    yaw: float
    texture: str
    tile_m: float
    uv_offset: tuple = (0.0, 0.0)
    kind: str = "prop"   # "prop" or "wall"

    def as_row(self) -> np.ndarray:
        return np.array([*self.centre, *self.size, self.yaw])


@dataclass(frozen=True)
class Environment:
    floor: tuple            # (x0, y0, x1, y1) of the floor rectangle at z = 0
    boxes: list             # walls first, then props
    textures: dict          # name -> uint8 (H,W,3)


# ---------------------------------------------------------------------------------------------
# textures


def _value_noise(rng, size: int, cells: int) -> np.ndarray:
    """Periodic value noise in [0, 1] on a cells x cells lattice, smoothstep-interpolated."""
    g = rng.random((cells, cells))
    x = (np.arange(size) + 0.5) * cells / size - 0.5
    i0 = np.floor(x).astype(int)
    f = x - i0
    f = f * f * (3 - 2 * f)
    i0 %= cells
    i1 = (i0 + 1) % cells
    rows = g[i0] * (1 - f)[:, None] + g[i1] * f[:, None]
    return rows[:, i0] * (1 - f)[None] + rows[:, i1] * f[None]


def fbm(rng, size: int, base_cells: int = 4, octaves: int = 7, gain: float = 0.6) -> np.ndarray:
    out, amp, total = np.zeros((size, size)), 1.0, 0.0
    cells = base_cells
    for _ in range(octaves):
        if cells > size:
            break
        out += amp * _value_noise(rng, size, cells)
        total += amp
        amp *= gain
        cells *= 2
    out /= total
    return (out - out.min()) / max(np.ptp(out), 1e-9)


def _wrap_paint(img, rows, cols, mask, colour, alpha):
    """Blend `colour` into img over a window (wrapping at the edges) where mask is True."""
    r, c = np.ix_(rows % img.shape[0], cols % img.shape[1])
    patch = img[r, c]
    a = (alpha * mask)[..., None]
    img[r, c] = patch * (1 - a) + np.asarray(colour) * a


def _blobs(img, rng, count, rmin, rmax, colours, alpha=(0.35, 0.9)):
    for _ in range(count):
        ry, rx = rng.uniform(rmin, rmax, 2)
        cy, cx = rng.uniform(0, img.shape[0]), rng.uniform(0, img.shape[1])
        angle = rng.uniform(0, np.pi)
        span = int(np.ceil(max(rx, ry)))
        rows = np.arange(int(cy) - span, int(cy) + span + 1)
        cols = np.arange(int(cx) - span, int(cx) + span + 1)
        dy, dx = rows[:, None] - cy, cols[None] - cx
        u = dx * np.cos(angle) + dy * np.sin(angle)
        v = -dx * np.sin(angle) + dy * np.cos(angle)
        wobble = 1 + 0.25 * np.sin(3 * np.arctan2(v, u) + rng.uniform(0, 6.3))
        mask = (u / rx) ** 2 + (v / ry) ** 2 < wobble
        _wrap_paint(img, rows, cols, mask, colours[int(rng.integers(len(colours)))], rng.uniform(*alpha))


def _glyph_rows(img, rng, count, px_range, colours):
    """Blocks of 'text': rows of random 3x5 glyph bitmaps."""
    for _ in range(count):
        px = int(rng.integers(*px_range))
        n_rows, n_chars = int(rng.integers(1, 5)), int(rng.integers(4, 16))
        bits = rng.random((n_rows, 6, n_chars, 4)) < 0.45
        bits[:, 5, :, :] = False   # line gap
        bits[:, :, :, 3] = False   # letter gap
        bits &= rng.random((n_rows, 1, n_chars, 1)) > 0.15   # word gaps
        mask = np.kron(bits.reshape(n_rows * 6, n_chars * 4), np.ones((px, px), bool))
        r0, c0 = rng.integers(0, img.shape[0]), rng.integers(0, img.shape[1])
        rows, cols = np.arange(r0, r0 + mask.shape[0]), np.arange(c0, c0 + mask.shape[1])
        _wrap_paint(img, rows, cols, mask, colours[int(rng.integers(len(colours)))], 0.95)


def _checkers(img, rng, count, px_range):
    for _ in range(count):
        px, n = int(rng.integers(*px_range)), int(rng.integers(3, 8))
        board = (np.add.outer(np.arange(n), np.arange(n)) % 2).astype(bool)
        mask = np.kron(board, np.ones((px, px), bool))
        r0, c0 = rng.integers(0, img.shape[0]), rng.integers(0, img.shape[1])
        rows, cols = np.arange(r0, r0 + n * px), np.arange(c0, c0 + n * px)
        _wrap_paint(img, rows, cols, np.ones_like(mask), (0.95, 0.95, 0.93), 1.0)
        _wrap_paint(img, rows, cols, mask, (0.05, 0.05, 0.06), 1.0)


def _grid_lines(size, period_rows, period_cols, width, row_shift=0.0):
    """Mask of mortar / grout lines; with row_shift every other row of cells is offset (bricks)."""
    r = np.arange(size)[:, None]
    c = np.arange(size)[None].astype(float)
    row_index = r // period_rows
    c = c + (row_index % 2) * row_shift * period_cols
    return ((r % period_rows) < width) | ((c % period_cols) < width)


def _mix(a, b, t):
    return np.asarray(a)[None, None] * (1 - t[..., None]) + np.asarray(b)[None, None] * t[..., None]


def make_texture(rng, size: int, style: str) -> np.ndarray:
    """A seeded tileable texture (size,size,3) uint8 in one of the styles ground, wall, crate."""
    noise = fbm(rng, size)
    fine = fbm(rng, size, base_cells=size // 32, octaves=3)
    if style == "ground":
        base = rng.uniform(0.35, 0.6) * np.array([1.0, rng.uniform(0.92, 1.0), rng.uniform(0.82, 0.95)])
        img = _mix(base * 0.7, np.minimum(base * 1.3, 1), noise)
        tiles = 16
        period = size // tiles
        jitter = rng.uniform(0.85, 1.15, (tiles, tiles))
        img *= np.kron(jitter, np.ones((period, period)))[..., None]
        img[_grid_lines(size, period, period, 3)] *= 0.45
        _blobs(img, rng, 60, 8, 110, [(0.15, 0.13, 0.12), (0.7, 0.68, 0.62), (0.35, 0.3, 0.22), (0.5, 0.2, 0.15)])
        _glyph_rows(img, rng, 10, (4, 9), [(0.95, 0.95, 0.9), (0.95, 0.8, 0.1)])
        _checkers(img, rng, 3, (10, 22))
    elif style == "wall":
        hue = [(0.62, 0.28, 0.2), (0.75, 0.7, 0.6), (0.45, 0.5, 0.55), (0.55, 0.45, 0.3), (0.3, 0.42, 0.35)]
        base = np.array(hue[int(rng.integers(len(hue)))])
        img = _mix(base * 0.65, np.minimum(base * 1.35, 1), noise)
        if rng.random() < 0.6:
            brick_h = size // 56
            img[_grid_lines(size, brick_h, brick_h * 3, 2, row_shift=0.5)] = (0.78, 0.76, 0.72)
        for _ in range(int(rng.integers(3, 7))):   # posters
            h, w = rng.integers(size // 10, size // 4, 2)
            r0, c0 = rng.integers(0, size, 2)
            colour = rng.uniform(0.1, 0.95, 3)
            _wrap_paint(img, np.arange(r0, r0 + h), np.arange(c0, c0 + w), np.ones((h, w), bool), colour, 1.0)
        _blobs(img, rng, 40, 6, 60, [(0.1, 0.1, 0.12), (0.9, 0.2, 0.5), (0.1, 0.6, 0.9), (0.95, 0.85, 0.2)])
        _glyph_rows(img, rng, 14, (3, 8), [(0.05, 0.05, 0.05), (0.95, 0.95, 0.95), (0.8, 0.1, 0.1)])
        _checkers(img, rng, 2, (6, 14))
    elif style == "crate":
        woods = [(0.62, 0.45, 0.26), (0.72, 0.58, 0.38), (0.45, 0.32, 0.2), (0.55, 0.55, 0.5), (0.3, 0.45, 0.6)]
        base = np.array(woods[int(rng.integers(len(woods)))])
        grain = fbm(rng, size, base_cells=4, octaves=5)
        stretched = np.repeat(grain[:, :: 8], 8, axis=1)[:, :size]
        img = _mix(base * 0.7, np.minimum(base * 1.25, 1), 0.5 * noise + 0.5 * stretched)
        img[_grid_lines(size, size // 6, size, 3)] *= 0.4
        frame = np.zeros((size, size), bool)
        frame[:, : size // 16] = frame[:, -size // 16:] = True
        img[frame] *= 0.75
        _glyph_rows(img, rng, 5, (5, 12), [(0.05, 0.05, 0.05), (0.75, 0.1, 0.1)])
        _blobs(img, rng, 15, 5, 40, [(0.2, 0.15, 0.1), (0.9, 0.9, 0.85)])
        _checkers(img, rng, 1, (8, 16))
    else:
        raise ValueError(f"unknown texture style {style!r}")
    img *= (0.85 + 0.3 * fine)[..., None]
    return np.clip(np.round(img * 255), 0, 255).astype(np.uint8)


def write_png(path: str | Path, image: np.ndarray, level: int = 3) -> None:
    """8-bit grey (H,W) or RGB (H,W,3) PNG; byte-identical for identical input."""
    img = np.ascontiguousarray(image, dtype=np.uint8)
    h, w = img.shape[:2]
    colour_type = 0 if img.ndim == 2 else 2
    raw = np.concatenate([np.zeros((h, 1), np.uint8), img.reshape(h, -1)], axis=1).tobytes()

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    header = struct.pack(">IIBBBBB", w, h, 8, colour_type, 0, 0, 0)
    Path(path).write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header)
                           + chunk(b"IDAT", zlib.compress(raw, level)) + chunk(b"IEND", b""))


# ---------------------------------------------------------------------------------------------
# layout


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from the 2D point p to each segment a[i] -> b[i]."""
    ab = b - a
    t = np.clip(np.sum((p - a) * ab, axis=1) / np.maximum(np.sum(ab * ab, axis=1), 1e-12), 0, 1)
    return np.linalg.norm(a + t[:, None] * ab - p, axis=1)


def _random_prop_size(rng):
    kind = rng.random()
    if kind < 0.5:      # crate
        s = rng.uniform(0.4, 1.0)
        return (s * rng.uniform(0.9, 1.2), s * rng.uniform(0.9, 1.2), s * rng.uniform(0.7, 1.1))
    if kind < 0.85:     # long box / bench / container
        return (rng.uniform(1.0, 2.2), rng.uniform(0.5, 1.2), rng.uniform(0.4, 1.3))
    return (rng.uniform(0.3, 0.6), rng.uniform(0.3, 0.6), rng.uniform(2.0, 3.0))   # pillar


def layout(rng, people_xy: list, camera_xy: np.ndarray) -> Environment:
    """Walls around everything that moves (3-5 m clear), boxes that hide no person."""
    paths = np.concatenate(list(people_xy) + [camera_xy])
    lo = paths.min(0) - WALL_MARGIN_M - rng.uniform(0, 2, 2)
    hi = paths.max(0) + WALL_MARGIN_M + rng.uniform(0, 2, 2)
    thickness = 0.3
    wall_h = rng.uniform(3.0, 4.5, 4)
    span = hi - lo
    walls = [
        ((lo[0] + hi[0]) / 2, lo[1] - thickness / 2, span[0] + 2 * thickness),
        ((lo[0] + hi[0]) / 2, hi[1] + thickness / 2, span[0] + 2 * thickness),
        (lo[0] - thickness / 2, (lo[1] + hi[1]) / 2, span[1]),
        (hi[0] + thickness / 2, (lo[1] + hi[1]) / 2, span[1]),
    ]
    boxes = []
    for i, (x, y, length) in enumerate(walls):
        size = (length, thickness, wall_h[i]) if i < 2 else (thickness, length, wall_h[i])
        boxes.append(Box((x, y, wall_h[i] / 2), size, 0.0, f"wall{i}", WALL_TILE_M,
                         tuple(rng.uniform(0, 1, 2)), "wall"))

    step = max(1, len(camera_xy) // 80)
    sight_a = np.concatenate([camera_xy[::step]] * len(people_xy))
    sight_b = np.concatenate([p[::step] for p in people_xy])
    movers = np.concatenate([p[::step] for p in people_xy])
    area = float(np.prod(span))
    wanted = int(np.clip(area / 10.0, 8, 40))
    placed: list[tuple[np.ndarray, float]] = []
    for _ in range(wanted * 40):
        if len(placed) >= wanted:
            break
        size = _random_prop_size(rng)
        r = 0.5 * float(np.hypot(size[0], size[1]))
        p = rng.uniform(lo + r + 0.2, hi - r - 0.2) if np.all(hi - lo > 2 * r + 0.4) else None
        if p is None:
            continue
        if np.min(np.linalg.norm(movers - p, axis=1)) < r + 0.8:
            continue
        if np.min(np.linalg.norm(camera_xy[::step] - p, axis=1)) < r + 0.5:
            continue
        if np.min(_segment_distance(p, sight_a, sight_b)) < r + 0.3:
            continue
        if any(np.linalg.norm(q - p) < r + rq + 0.1 for q, rq in placed):
            continue
        placed.append((p, r))
        tex = f"crate{int(rng.integers(CRATE_TEXTURES))}"
        boxes.append(Box((float(p[0]), float(p[1]), size[2] / 2), size, float(rng.uniform(0, np.pi)), tex,
                         CRATE_TILE_M, tuple(rng.uniform(0, 1, 2))))
    textures = {"ground": make_texture(rng, GROUND_PX, "ground")}
    for i in range(4):
        textures[f"wall{i}"] = make_texture(rng, WALL_PX, "wall")
    for i in range(CRATE_TEXTURES):
        textures[f"crate{i}"] = make_texture(rng, CRATE_PX, "crate")
    floor = (float(lo[0] - 1.0), float(lo[1] - 1.0), float(hi[0] + 1.0), float(hi[1] + 1.0))
    return Environment(floor, boxes, textures)
