"""TRAM's metric-scale estimator (tram-facts.md 1.7), for any depth source.

Per keyframe: r = metric / slam; start at the median of r over non-human pixels with
0 < metric < far; then `iterations` times keep pixels with 0 < s*slam < far and 0 < metric < far
and take the median of r over them; then minimise the mean Geman-McClure loss of
(s*slam - metric) (sigma 0.5 m) over that pixel set with BFGS from the median. The video's scale
is the median over keyframes. Inputs may be dense maps or sparse samples of equal shape.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize

FAR_M = 10.0
SIGMA_M = 0.5
ITERATIONS = 10
MIN_PIXELS = 20


def gmof(x: np.ndarray, sigma: float = SIGMA_M) -> np.ndarray:
    """Geman-McClure: sigma^2 x^2 / (sigma^2 + x^2)."""
    x2 = np.square(x)
    return sigma ** 2 * x2 / (sigma ** 2 + x2)


def keyframe_scale(metric_depth, slam_depth, human_mask=None, far: float = FAR_M, sigma: float = SIGMA_M,
                   iterations: int = ITERATIONS) -> float | None:
    """Scale s with s * slam_depth ~ metric_depth on one keyframe; None when too few pixels."""
    metric = np.asarray(metric_depth, dtype=np.float64).ravel()
    slam = np.asarray(slam_depth, dtype=np.float64).ravel()
    if metric.shape != slam.shape:
        raise ValueError(f"metric_depth {np.shape(metric_depth)} and slam_depth {np.shape(slam_depth)} differ")
    usable = np.isfinite(metric) & np.isfinite(slam) & (slam > 0)
    if human_mask is not None:
        human = np.asarray(human_mask).ravel()
        if human.shape != metric.shape:
            raise ValueError(f"human_mask {np.shape(human_mask)} does not match the depth {np.shape(metric_depth)}")
        usable &= ~(human.astype(np.float64) >= 0.5)
    near = usable & (metric > 0) & (metric < far)
    if np.count_nonzero(near) < MIN_PIXELS:
        return None
    ratio = np.where(usable, metric / np.where(slam > 0, slam, 1.0), np.nan)
    s = float(np.median(ratio[near]))
    keep = near
    for _ in range(iterations):
        keep = near & (s * slam > 0) & (s * slam < far)
        if np.count_nonzero(keep) < MIN_PIXELS:
            return s
        s = float(np.median(ratio[keep]))
    a, b = slam[keep], metric[keep]

    def loss(x):
        return float(np.mean(gmof(x[0] * a - b, sigma)))

    def grad(x):
        e = x[0] * a - b
        return np.array([np.mean(2.0 * sigma ** 4 * e * a / (sigma ** 2 + e * e) ** 2)])

    best = minimize(loss, np.array([s]), jac=grad, method="BFGS")
    value = float(best.x[0])
    return value if np.isfinite(value) and value > 0 else s


@dataclass
class ScaleEstimate:
    scale: float
    source: str                                  # e.g. "depth:sensor", "depth:zoed_n", "people"
    per_keyframe: list = field(default_factory=list)   # (frame index, scale or None)

    @property
    def used_keyframes(self) -> int:
        return sum(1 for _, s in self.per_keyframe if s is not None)


def estimate_scale(samples, source: str, **kwargs) -> ScaleEstimate:
    """samples: iterable of (frame_index, metric_depth, slam_depth, human_mask_or_None)."""
    per = [(int(i), keyframe_scale(m, s, h, **kwargs)) for i, m, s, h in samples]
    good = [s for _, s in per if s is not None]
    if not good:
        raise ValueError("no keyframe had enough pixels with valid depth (0 < depth < 10 m, not on a person) "
                         "to estimate the metric scale")
    return ScaleEstimate(float(np.median(good)), source, per)
