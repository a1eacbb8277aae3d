"""Correlation pyramid and lookup (4 levels, radius 3 -> 196 channels per pixel).

Lookup semantics are DROID's sampler: at level l the coordinates are divided by 2^l, the
(2r+1)^2 window around them is read bilinearly, corners outside the map count as zero, and the
channel index is (x offset) * (2r+1) + (y offset), x outer.

`CorrPyramid` stores the all-pairs volume (h*w x h*w per edge): fast, memory-hungry.
`OnTheFlyCorr` stores only the feature maps and builds each edge's volume when it is looked up,
a few edges at a time, then drops it: the same numbers in bounded memory. (DROID's CUDA "alt"
kernel instead correlates only at the sampled points.)
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

LEVELS = 4
RADIUS = 3


def _window(coords: torch.Tensor, radius: int) -> torch.Tensor:
    """coords (..., 2) -> sample points (..., 2r+1, 2r+1, 2) indexed [x offset, y offset]."""
    d = torch.arange(-radius, radius + 1, dtype=coords.dtype, device=coords.device)
    dx, dy = torch.meshgrid(d, d, indexing="ij")
    offsets = torch.stack([dx, dy], dim=-1)
    return coords[..., None, None, :] + offsets


def _normalise(points: torch.Tensor, h: int, w: int) -> torch.Tensor:
    # grid_sample with align_corners=False reads pixel centre x at (2x + 1) / w - 1 (exact for w = 1 too)
    return torch.stack([(2 * points[..., 0] + 1) / w - 1.0, (2 * points[..., 1] + 1) / h - 1.0], dim=-1)


def all_pairs(fmap1: torch.Tensor, fmap2: torch.Tensor) -> torch.Tensor:
    """(E, C, h, w) x2 -> (E, h, w, h, w), both maps divided by 4 as DROID does."""
    E, C, h, w = fmap1.shape
    a = fmap1.reshape(E, C, h * w) / 4.0
    b = fmap2.reshape(E, C, h * w) / 4.0
    return torch.bmm(a.transpose(1, 2), b).reshape(E, h, w, h, w)


class CorrPyramid:
    """All-pairs correlation of each edge's source and target features, average-pooled over the
    target axes into `levels` levels."""

    def __init__(self, fmap1: torch.Tensor, fmap2: torch.Tensor, levels: int = LEVELS, radius: int = RADIUS):
        self.radius = radius
        E, _, h, w = fmap1.shape
        corr = all_pairs(fmap1, fmap2).reshape(E * h * w, 1, h, w)
        self.pyramid = [corr]
        for _ in range(levels - 1):
            self.pyramid.append(F.avg_pool2d(self.pyramid[-1], 2, stride=2))
        self.shape = (E, h, w)

    def __call__(self, coords: torch.Tensor) -> torch.Tensor:
        """coords (E, h, w, 2) in target pixels -> (E, levels * (2r+1)^2, h, w)."""
        E, h, w = self.shape
        rd = 2 * self.radius + 1
        out = []
        for level, volume in enumerate(self.pyramid):
            h2, w2 = volume.shape[-2:]
            pts = _window(coords.reshape(E * h * w, 2) / 2 ** level, self.radius)
            grid = _normalise(pts, h2, w2).reshape(E * h * w, rd, rd, 2)
            sampled = F.grid_sample(volume, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
            out.append(sampled.reshape(E, h, w, rd * rd))
        return torch.cat(out, dim=-1).permute(0, 3, 1, 2).contiguous()


class OnTheFlyCorr:
    """Same lookup as CorrPyramid without storing any volume (the global BA's memory-light path):
    each call builds the volumes of `chunk` edges at a time, reads them and drops them, so memory
    stays at a few edges' worth however many edges the graph has.

    fmaps: (N, C, h, w) one map per frame; edges pick source ii and target jj at lookup time."""

    def __init__(self, fmaps: torch.Tensor, levels: int = LEVELS, radius: int = RADIUS, chunk: int = 2):
        self.fmaps, self.levels, self.radius, self.chunk = fmaps, levels, radius, chunk

    def __call__(self, coords: torch.Tensor, ii: torch.Tensor, jj: torch.Tensor) -> torch.Tensor:
        parts = []
        for s in range(0, len(ii), self.chunk):
            sl = slice(s, s + self.chunk)
            pyramid = CorrPyramid(self.fmaps[ii[sl]], self.fmaps[jj[sl]], self.levels, self.radius)
            parts.append(pyramid(coords[sl]))
        return torch.cat(parts)
