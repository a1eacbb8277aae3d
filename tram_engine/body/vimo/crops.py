"""Crops and camera geometry exactly as TRAM feeds VIMO (tram-facts.md §3.1, 3.3, 3.7)."""

from __future__ import annotations

import numpy as np
import torch
from scipy import ndimage

CROP_SIZE = 256
DILATION = 1.2           # the demo's box dilation
IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)


def box_centre_scale(boxes: np.ndarray, dilation: float = DILATION) -> tuple[np.ndarray, np.ndarray]:
    """(N,4) x1,y1,x2,y2 -> centres (N,2) and SPIN-style scales (N,): square side = 200 * scale."""
    boxes = np.asarray(boxes, dtype=np.float64)
    centre = 0.5 * (boxes[:, :2] + boxes[:, 2:4])
    size = np.maximum(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1])
    return centre, size / 200.0 * dilation


def crop(image_bgr: np.ndarray, centre, scale: float, size: int = CROP_SIZE) -> np.ndarray:
    """TRAM's crop (lib/utils/imutils.py `crop`, then scikit-image `resize` with its defaults and
    `astype('uint8')`), returned as a normalised (3,size,size) float32 RGB array.

    The window is whole pixels, [int(c - h/2), int(c + h/2)) with h = 200*scale + 1e-6, zero outside
    the image. The resize aligns pixel edges (not centres), first blurs every shrinking axis with a
    Gaussian of sigma (factor - 1)/2, mirrors at the window's border, and the result is truncated.
    """
    h = 200.0 * float(scale) + 1e-6
    cx, cy = float(centre[0]), float(centre[1])
    # int() truncates toward zero like numpy's astype(int) in TRAM's transform()
    x0, x1 = int(cx - h / 2), int(cx + h / 2)
    y0, y1 = int(cy - h / 2), int(cy + h / 2)
    if x1 <= x0 or y1 <= y0:
        raise ValueError(f"VIMO crop window is empty (centre {cx:.1f},{cy:.1f}, scale {scale})")
    H, W = image_bgr.shape[:2]
    window = np.zeros((y1 - y0, x1 - x0, 3), np.float64)
    sx0, sx1, sy0, sy1 = max(0, x0), min(W, x1), max(0, y0), min(H, y1)
    if sx1 > sx0 and sy1 > sy0:
        window[sy0 - y0:sy1 - y0, sx0 - x0:sx1 - x0] = image_bgr[sy0:sy1, sx0:sx1, ::-1]
    factors = np.array([window.shape[0] / size, window.shape[1] / size, 1.0])
    resized = window
    if np.any(factors > 1.0):  # skimage anti-aliases whenever any axis shrinks
        resized = ndimage.gaussian_filter(window, np.maximum(0.0, (factors - 1.0) / 2.0), mode="mirror")
    # skimage's mode 'reflect' is ndimage's 'mirror'; grid_mode aligns pixel edges
    resized = ndimage.zoom(resized, 1.0 / factors, order=1, mode="mirror", grid_mode=True)
    out = np.clip(resized, window.min(), window.max()).astype(np.uint8)
    rgb = out.astype(np.float32) / 255.0
    return ((rgb - IMAGENET_MEAN) / IMAGENET_STD).transpose(2, 0, 1).copy()


def bbox_features(centre: torch.Tensor, scale: torch.Tensor, focal: torch.Tensor,
                  principal: torch.Tensor) -> torch.Tensor:
    """CLIFF-style box encoding (N,3): position relative to the principal point and size, over focal."""
    b = 200.0 * scale
    return torch.stack([(centre[..., 0] - principal[..., 0]) / focal * 2.8,
                        (centre[..., 1] - principal[..., 1]) / focal * 2.8,
                        (b - 0.24 * focal) / (0.06 * focal)], dim=-1)


def camera_translation(cam: torch.Tensor, centre: torch.Tensor, scale: torch.Tensor, focal: torch.Tensor,
                       principal: torch.Tensor) -> torch.Tensor:
    """Weak-perspective (s, tx, ty) in the crop -> SMPL transl in the full image's camera frame."""
    bs = 200.0 * scale * cam[..., 0]
    return torch.stack([cam[..., 1] + 2 * (centre[..., 0] - principal[..., 0]) / bs,
                        cam[..., 2] + 2 * (centre[..., 1] - principal[..., 1]) / bs,
                        2 * focal / bs], dim=-1)
