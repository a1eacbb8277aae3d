"""Real human motion for the synthetic scenes: one AMASS clip, looped, chained and resampled (numpy).

Clip: AMASS's sample from human_body_prior (`amass_sample_human_body_prior/amass_sample.npz`,
500 frames at 120 Hz, a female subject stepping, kicking and turning; 1.3 m x 1.8 m of travel).
It is the only shared sample that travels: `amass_repo_samples/amass_sample.npz` stands still and
`dmpl_sample.npz` jumps in place for 2 s.

Looping and chaining. The clip turns by about -600 deg over its length, so chaining whole copies
re-anchored at the last heading would make the person circle inside ~2.5 m. We therefore cut the
loop window [a, b] (at least 2 s) whose last frame looks most like its first (joint positions and
velocities in the heading frame, and a heading change close to a whole number of turns); for this
clip that is frames 18..300 (2.35 s, one full turn, 1.75 m of travel). Copies of the window are
chained: each copy is turned about +Z and shifted so that its first frame sits at the last root
position (x, y) and heading of the sequence so far (the root path has no jumps), and the pose
difference left at the seam (joint rotations, root tilt, root height) is faded out over 0.4 s. The
person then travels about 0.75 m/s along a nearly straight line, as far as the scene needs.

AMASS stores a Z-up world and SMPL's body frame is Y-up, so the AMASS root orientation maps the
canonical body straight into our Z-up world. The template skeleton's pelvis sits at the origin,
so the root translation is the pelvis position.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..geometry import axis_angle_to_matrix, matrix_to_axis_angle
from ..skeleton import NUM_JOINTS, forward_kinematics, template_rest_joints
from .settings import repo_root

CLIPS = {"amass-hbp": ("human_motion", "amass_sample_human_body_prior", "amass_sample.npz")}
TEMPLATE_HEIGHT = 1.70   # stature of template_rest_joints(); AMASS translations are scaled by height / this
MIN_LOOP_S = 2.0
FADE_S = 0.4


@dataclass
class Clip:
    fps: float
    rotations: np.ndarray   # (N,24,3,3): 0 = global orientation (canonical -> world), 1..23 parent-relative
    trans: np.ndarray       # (N,3) root (pelvis) position


def shared_data_dir() -> Path:
    env = os.environ.get("TRAM_SHARED_DATA")
    return Path(env) if env else repo_root().parent / "shared" / "data"


def motion_file(motion: str) -> Path:
    """The .npz of a motion name (or path); a clear error when the shared data is absent. The
    procedural walk needs no data: it is written once into the synth cache."""
    if motion == "procedural-walk":
        from .gait import write_walk
        from .settings import default_cache_dir, renderer_version

        # named by the scene code's digest (gait.py in it): a changed walk is written anew
        path = default_cache_dir() / "motions" / f"procedural-walk-{renderer_version()[-12:]}.npz"
        return path if path.is_file() else write_walk(path)
    path = shared_data_dir().joinpath(*CLIPS[motion]) if motion in CLIPS else Path(motion)
    if not path.is_file():
        raise FileNotFoundError(
            f"motion clip {motion!r} not found at {path}: `tram synth` needs the shared human-motion data "
            f"(../shared/data/human_motion next to the repository, or set $TRAM_SHARED_DATA)")
    return path


def load_amass(path: str | Path) -> Clip:
    with np.load(path) as data:
        poses, trans, fps = data["poses"], data["trans"], float(data["mocap_framerate"])
    aa = np.zeros((len(poses), NUM_JOINTS, 3))
    aa[:, :22] = np.asarray(poses, dtype=np.float64)[:, :66].reshape(-1, 22, 3)  # SMPL-H hands dropped
    return Clip(fps, axis_angle_to_matrix(aa), np.asarray(trans, dtype=np.float64))


def heading(global_orient: np.ndarray) -> np.ndarray:
    """Yaw (radians about +Z) of the direction the body faces (its canonical +Z)."""
    forward = np.asarray(global_orient)[..., :, 2]
    return np.arctan2(forward[..., 1], forward[..., 0])


def yaw_matrices(angles) -> np.ndarray:
    a = np.asarray(angles, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1], R[..., 2, 2] = c, -s, s, c, 1.0
    return R


def find_loop(clip: Clip, min_seconds: float = MIN_LOOP_S) -> tuple[int, int]:
    """(a, b): the window whose frame b best continues as frame a (see the module docstring)."""
    joints, _ = forward_kinematics(template_rest_joints(), clip.rotations, clip.trans)
    yaw = np.unwrap(heading(clip.rotations[:, 0]))
    to_heading = yaw_matrices(-yaw)
    pos = np.einsum("nij,nkj->nki", to_heading, joints - joints[:, :1])
    vel = np.einsum("nij,nkj->nki", to_heading, np.gradient(joints, axis=0) * clip.fps)
    n, min_len = len(joints), round(min_seconds * clip.fps)
    if n <= min_len:
        return 0, n - 1
    best = (np.inf, 0, n - 1)
    for a in range(n - min_len):
        b = np.arange(a + min_len, n)
        turn = (yaw[b] - yaw[a] + np.pi) % (2 * np.pi) - np.pi
        score = (np.linalg.norm(pos[b] - pos[a], axis=-1).mean(-1)
                 + 0.05 * np.linalg.norm(vel[b] - vel[a], axis=-1).mean(-1) + 0.2 * np.abs(turn))
        k = int(np.argmin(score))
        if score[k] < best[0]:
            best = (score[k], a, int(b[k]))
    return best[1], best[2]


def chain(clip: Clip, a: int, b: int, length: int, phase: int = 0) -> Clip:
    """`length` frames at the clip rate: window [a, b] from frame a + phase, then re-anchored copies."""
    seg_R, seg_t = clip.rotations[a:b + 1], clip.trans[a:b + 1]
    n_seg = len(seg_R)
    fade_n = max(1, round(FADE_S * clip.fps))
    i = np.arange(1, n_seg)
    fade = np.where(i < fade_n, 0.5 * (1.0 + np.cos(np.pi * i / fade_n)), 0.0)
    parts_R, parts_t = [seg_R[phase:]], [seg_t[phase:]]
    total = n_seg - phase
    last_R, last_t = seg_R[-1], seg_t[-1]
    while total < length:
        turn = yaw_matrices(heading(last_R[0]) - heading(seg_R[0, 0]))
        R = seg_R[1:].copy()
        R[:, 0] = turn @ R[:, 0]
        residual = last_R @ np.swapaxes(seg_R[0], -1, -2)
        residual[0] = last_R[0] @ (turn @ seg_R[0, 0]).T
        R = axis_angle_to_matrix(fade[:, None, None] * matrix_to_axis_angle(residual)[None]) @ R
        t = np.empty((n_seg - 1, 3))
        t[:, :2] = last_t[:2] + ((seg_t[1:] - seg_t[0]) @ turn.T)[:, :2]
        t[:, 2] = seg_t[1:, 2] + fade * (last_t[2] - seg_t[0, 2])
        parts_R.append(R)
        parts_t.append(t)
        total += n_seg - 1
        last_R, last_t = R[-1], t[-1]
    return Clip(clip.fps, np.concatenate(parts_R)[:length], np.concatenate(parts_t)[:length])


def resample(clip: Clip, fps: float, frames: int) -> Clip:
    """Frames at `fps`, rotations slerped and translations interpolated (exact where rates divide)."""
    u = np.arange(frames) * (clip.fps / fps)
    if u[-1] > len(clip.trans) - 1 + 1e-9:
        raise ValueError(f"clip has {len(clip.trans)} frames, {frames} at {fps} fps need {u[-1] + 1:.0f}")
    i0 = np.minimum(np.floor(u).astype(int), len(clip.trans) - 2)
    frac = u - i0
    R0, R1 = clip.rotations[i0], clip.rotations[i0 + 1]
    step = matrix_to_axis_angle(np.swapaxes(R0, -1, -2) @ R1)
    R = R0 @ axis_angle_to_matrix(frac[:, None, None] * step)
    t = clip.trans[i0] * (1.0 - frac)[:, None] + clip.trans[i0 + 1] * frac[:, None]
    return Clip(float(fps), R, t)


def person_motion(clip: Clip, frames: int, fps: float, height: float, rng: np.random.Generator,
                  yaw: float = 0.0, start_xy=(0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """(rotations (F,24,3,3), transl (F,3)) for a person of `height` metres, starting at a random
    phase of the loop, turned by `yaw` and moved so that the first root is above `start_xy`.
    Root heights are as captured (scaled); the caller lifts the body onto the floor."""
    a, b = find_loop(clip)
    scaled = Clip(clip.fps, clip.rotations, clip.trans * (height / TEMPLATE_HEIGHT))
    phase = int(rng.integers(0, b - a))
    needed = int(np.ceil((frames - 1) * clip.fps / fps)) + 2
    out = resample(chain(scaled, a, b, needed, phase), fps, frames)
    turn = yaw_matrices(yaw)
    R = out.rotations.copy()
    R[:, 0] = turn @ R[:, 0]
    t = (out.trans - [out.trans[0, 0], out.trans[0, 1], 0.0]) @ turn.T
    t[:, :2] += np.asarray(start_xy, dtype=np.float64)
    return R, t
