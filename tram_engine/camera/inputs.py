"""Per-frame side inputs by file name: person masks (person white / non-zero on black) and metric
depth (16-bit PNG in millimetres, 0 and 65535 = no depth; or .npy in metres).

Masks come as 8- or 16-bit grey, RGB, RGBA, palette PNG or JPEG, 0/1 or 0/255: any non-zero value
is person (index masks with one value per person too). RGBA: a constant alpha (Blender and most
tools write 255 everywhere) says nothing, so the colour is read; a varying alpha is a cut-out and
is the mask. JPEG's lossy edges put small values into the background: those are read at half range.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np


def _keys(name: str, index: int) -> list[str]:
    stem = Path(name).stem
    return [stem, stem.split(".")[0], str(index)]


def index_folder(folder: str | Path, suffixes: tuple[str, ...]) -> dict[str, Path]:
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: folder not found")
    table: dict[str, Path] = {}
    for p in sorted(folder.iterdir()):
        if p.suffix.lower() not in suffixes:
            continue
        stem = p.stem
        for key in (stem, stem.split(".")[0]):
            table.setdefault(key, p)
        if stem.isdigit():
            table.setdefault(str(int(stem)), p)
    return table


def find(table: dict[str, Path], name: str, index: int) -> Path | None:
    for key in _keys(name, index):
        if key in table:
            return table[key]
    return None


MASK_SUFFIXES = (".png", ".jpg", ".jpeg")
# A frame more than this share person is more likely an inverted mask (person black on white).
INVERTED_SHARE = 0.5


def read_mask(path: Path) -> np.ndarray:
    """(H,W) uint8, 1 = person."""
    m = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if m is None:
        raise ValueError(f"{path}: cannot be read as a mask image")
    if m.ndim == 3 and m.shape[2] == 4:
        alpha = m[..., 3]
        if alpha.min() != alpha.max():
            return (alpha > np.iinfo(alpha.dtype).max // 2).astype(np.uint8)
        m = m[..., :3]
    if m.ndim == 3:
        m = m.max(axis=2)
    if path.suffix.lower() in (".jpg", ".jpeg"):
        return (m > np.iinfo(m.dtype).max // 2).astype(np.uint8)
    return (m > 0).astype(np.uint8)


@dataclass
class MaskSet:
    masks: list                   # per frame: (H,W) uint8 1 = person, or None where no file matched
    warnings: list = field(default_factory=list)


def load_masks(folder: str | Path, names: list[str], frames: range, size: tuple[int, int]) -> MaskSet:
    """The masks of `frames` (indices into `names`) from folder, matched by file name; size: (W, H)
    of the frames. Raises naming the file when a mask cannot be one of these frames' masks."""
    table = index_folder(folder, MASK_SUFFIXES)
    W, H = size
    masks, shares = [], []
    for i in frames:
        path = find(table, names[i], i)
        if path is None:
            masks.append(None)
            continue
        m = read_mask(path)
        h, w = m.shape
        if abs(w / h - W / H) > 0.02 * W / H:
            raise ValueError(f"{path}: the mask is {w}x{h}, the frames are {W}x{H} (another shape)")
        masks.append(m)
        shares.append(float(m.mean()))
    if not shares:
        raise ValueError(f"{folder}: no mask image matches the frame names (e.g. {names[frames[0]]})")
    out = MaskSet(masks)
    missing = [frames[k] for k, m in enumerate(masks) if m is None]
    if missing:
        out.warnings.append(f"{folder}: {len(missing)} of {len(masks)} frames have no mask (frames "
                            f"{missing[:10]}{'...' if len(missing) > 10 else ''}); nothing is masked there")
    if np.mean([s > INVERTED_SHARE for s in shares]) > 0.5:
        out.warnings.append(f"{folder}: the masks mark most of the image as person in most frames; masks are "
                            "person white (non-zero) on black: are these inverted?")
    return out


def parse_intrinsics(text: str, size: tuple[int, int] | None = None) -> list[float]:
    """'fx,fy,cx,cy' in pixels; size (W, H): the principal point must lie in the image."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 4 or not all(np.isfinite(values)):
        raise ValueError(f"--intrinsics takes 4 comma-separated numbers fx,fy,cx,cy, got {text!r}")
    fx, fy, cx, cy = values
    if fx <= 0 or fy <= 0:
        raise ValueError(f"--intrinsics {text!r}: focal lengths must be positive pixels")
    if size is not None and not (0 <= cx < size[0] and 0 <= cy < size[1]):
        raise ValueError(f"--intrinsics {text!r}: the principal point ({cx:g}, {cy:g}) is outside the "
                         f"{size[0]}x{size[1]} image")
    return values


def read_depth(path: Path) -> np.ndarray:
    if path.suffix.lower() == ".npy":
        try:
            d = np.load(path, allow_pickle=False)
        except (ValueError, OSError, EOFError) as exc:     # truncated, pickled objects, not an .npy
            raise ValueError(f"{path}: not a readable depth array ({exc})") from None
        if d.dtype.kind not in "fiu":
            raise ValueError(f"{path}: depth must be numbers in metres, got dtype {d.dtype}")
        d = d.astype(np.float32)
        if d.ndim != 2:
            raise ValueError(f"{path}: depth must be a 2-D array in metres, got shape {d.shape}")
        d[~np.isfinite(d)] = 0
        return d
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None or raw.dtype != np.uint16:
        raise ValueError(f"{path}: depth PNGs must be 16-bit (millimetres), got "
                         f"{'an unreadable file' if raw is None else raw.dtype}")
    d = raw.astype(np.float32) / 1000.0
    d[(raw == 0) | (raw == 65535)] = 0
    return d
