"""Crops and camera geometry exactly as TRAM feeds VIMO (tram-facts.md §3.1, 3.3, 3.7)."""

from __future__ import annotations

import cv2
import numpy as np
import torch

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
    """Square crop of side 200*scale around centre, zero outside the image, resized to size x size.

    Returns a normalised (3,size,size) float32 RGB array. One affine warp does crop, pad and resize;
    when shrinking a lot the image is blurred first, as an anti-aliased resize would.
    """
    side = 200.0 * float(scale)
    k = size / side
    src = image_bgr
    if k < 0.5:  # anti-alias like scikit-image's resize does when downsampling
        sigma = (1.0 / k - 1.0) / 2.0
        src = cv2.GaussianBlur(image_bgr, (0, 0), sigmaX=sigma, sigmaY=sigma)
    cx, cy = float(centre[0]), float(centre[1])
    # box coordinates are continuous (pixel i spans [i, i+1)); the crop's left edge maps to 0
    M = np.array([[k, 0.0, (side / 2 - cx) * k], [0.0, k, (side / 2 - cy) * k]])
    out = cv2.warpAffine(src, M, (size, size), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                         borderValue=(0, 0, 0))
    rgb = out[..., ::-1].astype(np.float32) / 255.0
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
