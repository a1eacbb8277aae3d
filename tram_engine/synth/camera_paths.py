"""Camera trajectories of the synthetic presets (numpy): OpenCV axes, camera-to-world, Z-up world.

All presets aim at the first person and keep the whole body in the frame: the working distance is
the one at which 1.35 x the stature fills the image height, about 3.7 m for a 1.70 m person at the
default 58 deg horizontal field of view and 16:9 (a 1-2 m follow distance would cut off the legs).

  walk-along  handheld, following behind and to one side of the direction of travel, with a
              walking bob (1.8 Hz, ~1.5 cm), sway and small rotational shake (~0.6 deg).
  orbit       circles the person (whose position it follows, smoothed) at about 0.5 rad/s, height
              varying 1.4-1.8 m, light shake.
  pan         stands 4.5+ m to the side of the middle of the paths and turns to follow the person;
              a few centimetres of handheld sway are the only translation.
  static      exactly fixed (identical pose on every frame), far enough to the side that
              everyone's whole path stays in view.
  long        like walk-along, 15 % further away, with the viewing angle sweeping from behind-side
              round to front-side and back every 24 s; at its default 900 frames (30 s) the camera
              covers more than 20 m.
  close-follow  walk-along at a 2.0-2.4 m follow distance, aimed at the hips: the person covers a
              large share of the frame (their lower legs often leave it), as in handheld footage
              taken walking just behind someone.
"""

from __future__ import annotations

import numpy as np

from ..geometry import axis_angle_to_matrix

UP = np.array([0.0, 0.0, 1.0])


def intrinsics(focal: float, width: int, height: int) -> np.ndarray:
    """K with the principal point at the image centre (cx = W/2, cy = H/2, OpenCV pixel centres)."""
    return np.array([[focal, 0.0, width / 2.0], [0.0, focal, height / 2.0], [0.0, 0.0, 1.0]])


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Camera-to-world rotations (...,3,3), OpenCV axes, no roll (x stays horizontal)."""
    z = np.asarray(target, dtype=np.float64) - eye
    z = z / np.linalg.norm(z, axis=-1, keepdims=True)
    x = np.cross(z, UP)
    x = x / np.linalg.norm(x, axis=-1, keepdims=True)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=-1)


def smooth(x: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing along axis 0 (sigma in samples), edges held."""
    x = np.asarray(x, dtype=np.float64)
    if sigma <= 0 or len(x) < 2:
        return x.copy()
    half = int(np.ceil(3 * sigma))
    w = np.exp(-0.5 * (np.arange(-half, half + 1) / sigma) ** 2)
    w /= w.sum()
    padded = np.concatenate([np.repeat(x[:1], half, 0), x, np.repeat(x[-1:], half, 0)])
    return np.stack([np.convolve(padded[:, i], w, mode="valid") for i in range(x.shape[1])], axis=1)


def band_noise(rng: np.random.Generator, n: int, fps: float, dims: int, low_hz: float, high_hz: float,
               components: int = 6) -> np.ndarray:
    """(n, dims) smooth noise, a sum of sinusoids in [low_hz, high_hz] with unit RMS per dimension."""
    t = np.arange(n) / fps
    out = np.zeros((n, dims))
    for d in range(dims):
        freq = rng.uniform(low_hz, high_hz, components)
        phase = rng.uniform(0, 2 * np.pi, components)
        amp = rng.uniform(0.5, 1.0, components)
        out[:, d] = (amp * np.sin(2 * np.pi * freq * t[:, None] + phase)).sum(1) / np.sqrt(0.5 * (amp ** 2).sum())
    return out


def fit_distance(stature: float, K: np.ndarray, height_px: int, fill: float = 1.35) -> float:
    return fill * stature * K[1, 1] / height_px


def _shake(rng, R, n, fps, degrees):
    angles = np.radians(degrees) * band_noise(rng, n, fps, 3, 0.3, 2.0)
    return R @ axis_angle_to_matrix(angles)


def _travel_directions(root_xy: np.ndarray, fps: float, rng: np.random.Generator) -> np.ndarray:
    """(F,2) unit direction of travel, smoothed over ~1.5 s; a random one for a person standing still."""
    overall = root_xy[-1] - root_xy[0]
    if np.linalg.norm(overall) < 0.2:
        a = rng.uniform(0, 2 * np.pi)
        overall = np.array([np.cos(a), np.sin(a)])
    vel = smooth(np.gradient(root_xy, axis=0), 1.5 * fps)
    speed = np.linalg.norm(vel, axis=1, keepdims=True)
    fallback = overall / np.linalg.norm(overall)
    return np.where(speed > 1e-3, vel / np.maximum(speed, 1e-9), fallback)


def camera_track(preset: str, roots: np.ndarray, stature: float, K: np.ndarray, width: int, height: int,
                 fps: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(R (F,3,3), C (F,3)) for `preset`. roots (P,F,3): the camera follows person 0 (of height
    `stature`); static and pan frame the paths of everyone."""
    root = roots[0]
    n = len(root)
    t = np.arange(n) / fps
    dist = fit_distance(stature, K, height)
    aim_z = 0.52 * stature
    xy = smooth(root[:, :2], 0.5 * fps)
    target = np.column_stack([xy, np.full(n, aim_z)])
    direction = _travel_directions(root[:, :2], fps, rng)
    left = np.column_stack([-direction[:, 1], direction[:, 0]])
    side = float(rng.choice([-1.0, 1.0]))

    if preset in ("walk-along", "long", "close-follow"):
        if preset == "walk-along":
            angle = np.full(n, np.radians(rng.uniform(25, 40)))
            d, eye_h = dist, rng.uniform(1.45, 1.65)
        elif preset == "close-follow":
            angle = np.full(n, np.radians(rng.uniform(15, 30)))
            d, eye_h = rng.uniform(2.0, 2.4), rng.uniform(1.5, 1.65)
            target[:, 2] = 0.6 * stature
        else:
            angle = np.radians(rng.uniform(30, 45) + 45 * (1 - np.cos(2 * np.pi * t / 24.0)))
            d, eye_h = 1.15 * dist, rng.uniform(1.5, 1.7)
        offset = -np.cos(angle)[:, None] * direction + side * np.sin(angle)[:, None] * left
        eye = np.column_stack([xy + d * offset, np.full(n, eye_h)])
        step_hz = rng.uniform(1.7, 1.9)
        eye[:, 2] += 0.015 * np.sin(2 * np.pi * step_hz * t)
        eye[:, :2] += 0.01 * np.sin(np.pi * step_hz * t)[:, None] * left
        eye += 0.01 * band_noise(rng, n, fps, 3, 0.2, 1.0)
        return _shake(rng, look_at(eye, target), n, fps, 0.6), eye

    if preset == "orbit":
        centre = smooth(root[:, :2], 1.0 * fps)
        omega = side * min(0.5, 1.5 * np.pi / max(t[-1], 1e-6))
        phi = rng.uniform(0, 2 * np.pi) + omega * t
        eye = np.column_stack([centre + dist * np.column_stack([np.cos(phi), np.sin(phi)]),
                               1.6 + 0.2 * np.sin(2 * np.pi * t / 7.0 + rng.uniform(0, 2 * np.pi))])
        aim = np.column_stack([centre, np.full(n, aim_z)])
        eye += 0.005 * band_noise(rng, n, fps, 3, 0.2, 1.0)
        return _shake(rng, look_at(eye, aim), n, fps, 0.3), eye

    everyone = roots[:, :, :2].reshape(-1, 2)
    overall = direction.mean(0)
    if preset == "leave-return":
        # Framed on where person 0 starts and ends and on the others while he is away, so he leaves
        # the picture; his way out sets the axis (out and back, the mean direction is nothing).
        edge = max(1, n // 7)
        everyone = np.concatenate([root[:edge, :2], root[-edge:, :2], roots[1:, n // 3: 2 * n // 3, :2].reshape(-1, 2)])
        overall = direction[: n // 2].mean(0)
    mid = 0.5 * (everyone.min(0) + everyone.max(0))
    overall = overall / np.linalg.norm(overall)
    normal = side * np.array([-overall[1], overall[0]])
    extent = np.ptp(everyone @ overall)
    if preset == "pan":
        base = np.append(mid + max(dist, 4.5) * normal, rng.uniform(1.4, 1.7))
        eye = base + 0.03 * band_noise(rng, n, fps, 3, 0.1, 0.6)
        aim = np.column_stack([smooth(root[:, :2], 0.3 * fps), np.full(n, aim_z)])
        return _shake(rng, look_at(eye, aim), n, fps, 0.3), eye
    if preset in ("static", "crossing", "leave-return"):
        d = max(dist, (0.5 * extent + 1.0) * K[0, 0] / (0.5 * width))
        eye = np.append(mid + d * normal, rng.uniform(1.4, 1.7))
        R = look_at(eye, np.append(mid, aim_z))
        return np.repeat(R[None], n, 0), np.repeat(eye[None], n, 0)
    raise ValueError(f"unknown synth preset {preset!r}")
