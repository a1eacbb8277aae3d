"""A stand-in for the depth network on rendered scenes: the true depth with ZoeD_N-like errors.

Not a model. It lets the scale path (keyframes -> depth backend -> TRAM's estimator) be checked
end to end where the true depth is known, with the failure modes the estimator must survive:
a metric network trained indoors (NYU, <= 10 m) saturates: far surfaces are read short, more so
the farther they are, never much past its 10 m ceiling; it gives arbitrary large values where
there is no surface (sky), reads people wrongly, and has per-frame scale error and pixel noise.
Within its range it is taken as unbiased: an in-range bias passes straight into TRAM's scale
(the estimator trusts every pixel under 10 m), which no alignment can undo.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .base import DepthBackend, check_images


@dataclass(frozen=True)
class Corruption:
    far_start_m: float = 7.0          # beyond this, depth is compressed towards ...
    ceiling_m: float = 10.0           # ... this value (tanh): 9 m reads 8.4, 10 m 9.2, 13 m 9.9
    sky_range_m: tuple = (6.0, 30.0)  # no-surface pixels get a uniform value here
    noise: float = 0.05               # multiplicative log-normal sigma per pixel
    frame_scale: float = 0.02         # per-keyframe global scale error sigma
    person_factor: float = 0.7        # people read this much closer (the mask should exclude them)
    seed: int = 0


class CorruptedTruthDepth(DepthBackend):
    """depth_by_frame: {frame index: true planar depth (H,W) in metres, 0 = no surface}; person
    masks (non-zero = person) optionally, to corrupt those pixels too."""

    name = "truth+corruption"
    valid_range = (1e-3, 10.0)

    def __init__(self, depth_by_frame: dict, masks: dict | None = None, corruption: Corruption = Corruption()):
        self.depth = depth_by_frame
        self.masks = masks or {}
        self.c = corruption

    def predict(self, images, frame_ids=None) -> np.ndarray:
        images = check_images(images)
        if frame_ids is None or len(frame_ids) != len(images):
            raise ValueError("CorruptedTruthDepth needs the frame index of every image (frame_ids)")
        H, W = images.shape[1:3]
        out = np.empty((len(images), H, W), np.float32)
        for i, frame in enumerate(frame_ids):
            if frame not in self.depth:
                raise ValueError(f"no true depth for frame {frame}")
            out[i] = self._corrupt(int(frame), W, H)
        return out

    def _corrupt(self, frame: int, W: int, H: int) -> np.ndarray:
        c = self.c
        rng = np.random.default_rng([c.seed, frame])
        z = cv2.resize(np.asarray(self.depth[frame], np.float32), (W, H), interpolation=cv2.INTER_NEAREST)
        room = c.ceiling_m - c.far_start_m
        d = np.where(z > c.far_start_m, c.far_start_m + room * np.tanh((z - c.far_start_m) / room), z)
        d *= np.exp(rng.normal(0.0, c.noise, z.shape)) * (1.0 + rng.normal(0.0, c.frame_scale))
        if frame in self.masks:
            person = cv2.resize(np.asarray(self.masks[frame], np.uint8), (W, H), interpolation=cv2.INTER_NEAREST) > 0
            d[person] *= c.person_factor
        sky = z <= 0
        d[sky] = rng.uniform(*c.sky_range_m, size=int(sky.sum()))
        return d.astype(np.float32)
