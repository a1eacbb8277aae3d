"""The depth stage's interface: RGB images in, metric depth maps (metres) out.

TRAM aligns metric depth to SLAM depth on keyframes only (tram-facts.md 1.7): each keyframe is
stretched to the SLAM image size, predicted, and compared pixel for pixel. `keyframe_depth_maps`
does that for any backend, in batches.
"""

from __future__ import annotations

import contextlib
from abc import ABC, abstractmethod

import cv2
import numpy as np
import torch


class DepthBackend(ABC):
    """A metric depth source. `valid_range` is (near, far) in metres: values outside it are not
    predictions the model was trained to make (ZoeD_N: NYU, up to 10 m)."""

    name: str = "depth"
    valid_range: tuple[float, float] = (0.0, float("inf"))

    @abstractmethod
    def predict(self, images: np.ndarray, frame_ids=None) -> np.ndarray:
        """images: (N,H,W,3) uint8 RGB; returns (N,H,W) float32 depth in metres, same size.
        frame_ids: the frame index of each image; networks ignore it, ground-truth sources need it."""


def float32_region(device_type: str):
    """Autocast off, so the enclosed ops run in float32; meta tensors (full-size shape checks)
    have no autocast to turn off."""
    return contextlib.nullcontext() if device_type == "meta" else torch.autocast(device_type, enabled=False)


def check_images(images) -> np.ndarray:
    images = np.asarray(images)
    if images.ndim != 4 or images.shape[-1] != 3:
        raise ValueError(f"depth input must be (N,H,W,3) RGB images, got shape {images.shape}")
    if images.dtype != np.uint8:
        raise ValueError(f"depth input must be uint8 RGB, got {images.dtype}")
    return images


def keyframe_depth_maps(backend: DepthBackend, frames, keyframes, size: tuple[int, int], batch_size: int = 4,
                        bgr: bool = True) -> dict[int, np.ndarray]:
    """{keyframe index: depth (H,W) at size=(W,H)}. frames: (frame index, image) pairs in any
    order, e.g. a video reader's stream (BGR by default); only keyframes are kept and predicted,
    in batches, each stretched to `size` first, as TRAM does."""
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    W, H = int(size[0]), int(size[1])
    wanted = {int(k) for k in keyframes}
    out: dict[int, np.ndarray] = {}
    batch, ids = [], []

    def flush():
        depth = backend.predict(np.stack(batch), frame_ids=list(ids))
        out.update({k: d for k, d in zip(ids, depth)})
        batch.clear()
        ids.clear()

    for index, img in frames:
        if int(index) not in wanted or int(index) in out or int(index) in ids:
            continue
        img = np.asarray(img)
        if bgr:
            img = img[:, :, ::-1]
        batch.append(cv2.resize(np.ascontiguousarray(img), (W, H), interpolation=cv2.INTER_LINEAR))
        ids.append(int(index))
        if len(batch) == batch_size:
            flush()
    if batch:
        flush()
    missing = sorted(wanted - set(out))
    if missing:
        raise ValueError(f"keyframes {missing[:10]} are not among the frames given")
    return out
