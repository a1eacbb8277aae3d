"""Per-frame side inputs by file name: person masks (8-bit PNG, non-zero = person) and metric depth
(16-bit PNG in millimetres, 0 and 65535 = no depth; or .npy in metres)."""

from __future__ import annotations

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


def read_mask(path: Path) -> np.ndarray:
    m = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if m is None:
        raise ValueError(f"{path}: cannot be read as a mask image")
    if m.ndim == 3:
        m = m.max(axis=2)
    return (m > 0).astype(np.uint8)


def read_depth(path: Path) -> np.ndarray:
    if path.suffix.lower() == ".npy":
        d = np.load(path, allow_pickle=False).astype(np.float32)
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
