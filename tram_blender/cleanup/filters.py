"""Jitter filters over time (axis 0) for positions and quaternions, plain numpy.

Butterworth: 2nd-order low-pass run forwards then backwards (zero phase, so the motion is not
delayed). One-Euro (Casiez et al. 2012): adaptive low-pass whose cutoff rises with speed; it is
causal and lags, so for baking it runs both ways and the two passes are averaged (their lags
cancel on steady motion).
Quaternions are put on one hemisphere first (q and -q are the same rotation, but averaging them
cancels), filtered per component and renormalised.
"""

from __future__ import annotations

import numpy as np

# Strength 0..1 -> Butterworth cutoff, from light (12 Hz) to heavy (2 Hz) smoothing.
LIGHT_HZ, HEAVY_HZ = 12.0, 2.0


def cutoff_for_strength(strength: float, fps: float) -> float:
    s = float(np.clip(strength, 0.0, 1.0))
    hz = LIGHT_HZ * (HEAVY_HZ / LIGHT_HZ) ** s      # geometric: equal steps feel equal
    return min(hz, 0.45 * fps)


def _biquad(fc: float, fs: float):
    k = np.tan(np.pi * fc / fs)
    norm = 1.0 / (1.0 + np.sqrt(2.0) * k + k * k)
    b = np.array([k * k, 2 * k * k, k * k]) * norm
    a = np.array([2.0 * (k * k - 1.0), 1.0 - np.sqrt(2.0) * k + k * k]) * norm
    return b, a


def _run(x: np.ndarray, b, a) -> np.ndarray:
    y = np.empty_like(x)
    x1 = x2 = x[0]
    y1 = y2 = x[0]          # start at rest on the first value: no start-up transient
    for n in range(len(x)):
        y[n] = b[0] * x[n] + b[1] * x1 + b[2] * x2 - a[0] * y1 - a[1] * y2
        x2, x1, y2, y1 = x1, x[n], y1, y[n]
    return y


def butterworth(x: np.ndarray, cutoff_hz: float, fps: float) -> np.ndarray:
    """Zero-phase 2nd-order low-pass of x (F, ...) along axis 0. Ends are padded with a point
    reflection, which keeps the end values and slopes."""
    x = np.asarray(x, dtype=np.float64)
    if len(x) < 3 or cutoff_hz >= 0.5 * fps:
        return x.copy()
    pad = min(len(x) - 1, int(np.ceil(3 * fps / cutoff_hz)))
    head = 2 * x[0] - x[pad:0:-1]
    tail = 2 * x[-1] - x[-2:-pad - 2:-1]
    z = np.concatenate([head, x, tail])
    b, a = _biquad(cutoff_hz, fps)
    z = _run(z, b, a)
    z = _run(z[::-1], b, a)[::-1]
    return z[pad:pad + len(x)]


def one_euro(x: np.ndarray, fps: float, min_cutoff: float = 1.0, beta: float = 0.5,
             d_cutoff: float = 1.0) -> np.ndarray:
    """One-Euro filter of x (F, ...) along axis 0; the cutoff follows the speed of each channel."""
    x = np.asarray(x, dtype=np.float64)
    dt = 1.0 / fps

    def alpha(cutoff):
        tau = 1.0 / (2 * np.pi * cutoff)
        return 1.0 / (1.0 + tau / dt)

    y = np.empty_like(x)
    y[0] = x[0]
    dx = np.zeros_like(x[0])
    for n in range(1, len(x)):
        dx = dx + alpha(d_cutoff) * ((x[n] - y[n - 1]) / dt - dx)
        a = alpha(min_cutoff + beta * np.abs(dx))
        y[n] = y[n - 1] + a * (x[n] - y[n - 1])
    return y


def hemisphere(q: np.ndarray) -> np.ndarray:
    """Flip quaternions (F, ..., 4) so consecutive ones have a positive dot product."""
    q = np.array(q, dtype=np.float64, copy=True)
    for n in range(1, len(q)):
        dot = np.sum(q[n] * q[n - 1], axis=-1, keepdims=True)
        q[n] = np.where(dot < 0, -q[n], q[n])
    return q


def smooth_quaternions(q: np.ndarray, fps: float, strength: float, method: str = "butterworth") -> np.ndarray:
    q = hemisphere(q)
    out = smooth_positions(q, fps, strength, method)
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def smooth_positions(x: np.ndarray, fps: float, strength: float, method: str = "butterworth") -> np.ndarray:
    if strength <= 0:
        return np.array(x, dtype=np.float64, copy=True)
    if method == "butterworth":
        return butterworth(x, cutoff_for_strength(strength, fps), fps)
    if method == "one_euro":
        # Strength lowers the resting cutoff from 4 Hz to 0.4 Hz; fast moves still pass.
        cutoff = 4.0 * 0.1 ** float(np.clip(strength, 0, 1))
        x = np.asarray(x, dtype=np.float64)
        forward = one_euro(x, fps, min_cutoff=cutoff, beta=0.3)
        backward = one_euro(x[::-1], fps, min_cutoff=cutoff, beta=0.3)[::-1]
        return 0.5 * (forward + backward)
    raise ValueError(f"unknown filter {method!r}; use 'butterworth' or 'one_euro'")
