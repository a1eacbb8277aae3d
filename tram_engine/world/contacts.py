"""Foot contacts and keeping feet on the floor, in the world frame."""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.ndimage import gaussian_filter1d
from scipy.sparse.linalg import spsolve

from ..contract.schema import PersonTrack
from ..skeleton import ABOVE_SOLE, forward_kinematics, frame_runs
from .foot_hold import hold_planted_feet

CONTACT_HEIGHT_M = 0.05
CONTACT_SPEED_MPS = 0.6
SPEED_WINDOW_S = 1.0 / 3.0   # foot speed is measured over this span
SNAP_LIMIT_M = 0.10          # a slow lowest foot this close to the floor is standing on it
ROOT_SIGMA_FRAMES = 3.0      # TRAM's world-root smoothing
# The root's distance from the camera is smoothed about like a Gaussian of this sigma: it comes from
# the body's size in pixels, which swings with every stride (a jogging rugby player through a
# 14-degree lens: +-1 m at 3 steps a second) and with a pose (one bent over the ball for 8 frames
# between two short gaps: 2.8 m towards the camera).
DEPTH_SMOOTHING_S = 0.2
DEPTH_MAX_GAP_S = 0.5        # a track's gap this short is bridged: nobody moves metres along the view in it
LOCK_WINDOW_S = 1.0          # foot locking takes out the slide that changes within about this span
LOCK_SMOOTHING_FRAMES = 1.5  # smoothed so a foot's frame-to-frame jitter does not shake the body
SIDES = ((7, 10), (8, 11))   # (ankle, toe) for left and right


def sole_heights(joints_world: np.ndarray) -> np.ndarray:
    """(M,2): the lower sole height of each foot (ankle or toe joint less its height above the sole)."""
    out = np.empty((len(joints_world), 2))
    for s, (ankle, toe) in enumerate(SIDES):
        out[:, s] = np.minimum(joints_world[:, ankle, 2] - ABOVE_SOLE[ankle], joints_world[:, toe, 2] - ABOVE_SOLE[toe])
    return out


def foot_contacts(joints_world: np.ndarray, frames: np.ndarray, fps: float) -> np.ndarray:
    """(M,2) bool: the foot is low and slow."""
    heights = sole_heights(joints_world)
    return (heights < CONTACT_HEIGHT_M) & (foot_speeds(joints_world, frames, fps) < CONTACT_SPEED_MPS)


def foot_speeds(joints_world: np.ndarray, frames: np.ndarray, fps: float) -> np.ndarray:
    """(M,2) speed of each foot (the faster of its ankle and toe joints), m/s, in 3D: a planted foot
    does not move at all, and a foot rising in a jump is not planted.

    Measured as the displacement across a window of SPEED_WINDOW_S, not frame to frame: a monocular
    body's depth jitters by centimetres per frame (on the tennis clip a planted foot shows 0.4-1.7 m/s
    frame to frame), which averages out over the window, while a swinging foot keeps moving through it.
    """
    half = max(1, int(round(0.5 * SPEED_WINDOW_S * fps)))
    speed = np.zeros((len(frames), 2))
    for s, (ankle, toe) in enumerate(SIDES):
        for joint in (ankle, toe):
            p = joints_world[:, joint]
            v = np.zeros(len(p))
            for run in frame_runs(frames):
                seg, n = p[run], run.stop - run.start
                if n < 2:
                    continue
                i = np.arange(n)
                a, b = np.maximum(i - half, 0), np.minimum(i + half, n - 1)
                v[run] = np.linalg.norm(seg[b] - seg[a], axis=1) * fps / (b - a)
            speed[:, s] = np.maximum(speed[:, s], v)
    return speed


def smooth_depth_along_rays(root: np.ndarray, centres: np.ndarray, frames: np.ndarray, sigma_frames: float,
                            max_gap_frames: float = 1.0) -> np.ndarray:
    """(M,3) world root positions moved along their camera rays only, to where the root's world
    path is smooth.

    A monocular body's distance from the camera comes from its size in pixels and jitters by
    several percent a frame, while its direction from the camera is exact to a pixel or two. So each
    frame keeps its ray (the root stays on the person in the picture) and only the distance along
    it changes: the one closest to the measured distances whose world path has the least
    acceleration. The smoothing is in the world, not the camera frame: a handheld camera's own
    surge is real motion of the camera, and smoothing the distance in the camera frame would put
    that surge into the person.
    Minimises sum (l - l0)^2 + k^2 |second difference of C + l d|^2 per stretch of frames (gaps up to
    max_gap_frames joined, the second difference taken over the frames' real spacing), with k set so
    that the frequency passed at half amplitude is a Gaussian's of sigma_frames:
    1/(1 + k^2 w^4) = exp(-sigma^2 w^2 / 2) = 1/2.
    """
    out = np.array(root, dtype=np.float64)
    frames = np.asarray(frames)
    k2 = (sigma_frames ** 2 / (2 * np.log(2))) ** 2
    for part in frame_runs(frames, max_gap_frames):
        n = part.stop - part.start
        if n < 3:
            continue
        C = np.asarray(centres[part], dtype=np.float64)
        ray = out[part] - C
        l0 = np.linalg.norm(ray, axis=1)
        if np.any(l0 < 1e-6):
            continue
        d = ray / l0[:, None]
        A = sparse.block_diag([x[:, None] for x in d], format="csr")              # (3n, n): l -> positions
        L = sparse.kron(_second_difference(frames[part].astype(np.float64)), sparse.identity(3), format="csr")
        LA = L @ A
        lhs = sparse.identity(n, format="csr") + k2 * (LA.T @ LA)
        rhs = l0 - k2 * (LA.T @ (L @ C.reshape(-1)))
        out[part] = C + spsolve(lhs.tocsc(), rhs)[:, None] * d
    return out


def _second_difference(times: np.ndarray):
    """(n-2, n) sparse: acceleration times one frame squared at each inner sample, over uneven
    spacing (1, -2, 1 where the frames are consecutive)."""
    h1, h2 = np.diff(times)[:-1], np.diff(times)[1:]
    n = len(times)
    rows = np.repeat(np.arange(n - 2), 3)
    cols = (np.arange(n - 2)[:, None] + np.arange(3)).ravel()
    values = np.column_stack([2 / (h1 * (h1 + h2)), -2 / (h1 * h2), 2 / (h2 * (h1 + h2))]).ravel()
    return sparse.csr_matrix((values, (rows, cols)), shape=(n - 2, n))


def smooth_root_and_plant(person: PersonTrack, fps: float, camera_centres: np.ndarray | None = None,
                          stance: np.ndarray | None = None) -> None:
    """In place: the root's distance from the camera smoothed along each frame's ray (where the
    camera centres of the person's frames are given), TRAM's Gaussian smoothing of the world root,
    then vertical corrections that put the lower foot on the floor wherever a foot is in contact
    (smoothed, so there are no pops), and wherever a foot is under the floor, then planted feet
    locked against sliding. stance (M,2): the planted feet where the picture can say
    (tram_engine.world.stance.planted_feet); they are the feet put on the floor, each is held at one
    place by turning its leg, and they are the contacts."""
    frames = person.frames
    if camera_centres is not None:
        along = smooth_depth_along_rays(person.joints_world[:, 0], camera_centres, frames, DEPTH_SMOOTHING_S * fps,
                                        DEPTH_MAX_GAP_S * fps) - person.joints_world[:, 0]
        person.joints_world = person.joints_world + along[:, None]
        person.transl_world = person.transl_world + along
    root = person.joints_world[:, 0].copy()
    smoothed = root.copy()
    for run in frame_runs(frames):
        if run.stop - run.start > 2:
            smoothed[run] = gaussian_filter1d(root[run], ROOT_SIGMA_FRAMES, axis=0, mode="nearest")
    shift = smoothed - root
    person.joints_world = person.joints_world + shift[:, None]
    person.transl_world = person.transl_world + shift
    heights = sole_heights(person.joints_world)
    low = heights.min(axis=1)
    lowest = np.argmin(heights, axis=1)
    if stance is None:
        slow = foot_speeds(person.joints_world, frames, fps)[np.arange(len(low)), lowest] < CONTACT_SPEED_MPS
    else:
        slow = stance[np.arange(len(low)), lowest]
    # Nobody walks through the floor: a foot a little under it is lifted whatever its speed. On the
    # tennis clip the server's feet were 5-12 cm under for 30 frames after each serve.
    sunk = (low < 0) & (low > -SNAP_LIMIT_M)
    dz = np.where((slow & (np.abs(low) < SNAP_LIMIT_M)) | sunk, -low, np.nan)
    # Fill the frames between contacts by interpolation so corrections fade in and out.
    idx = np.arange(len(dz))
    good = np.isfinite(dz)
    if good.any():
        dz = np.interp(idx, idx[good], dz[good])
        for run in frame_runs(frames):
            if run.stop - run.start > 2:
                dz[run] = gaussian_filter1d(dz[run], 2.0, mode="nearest")
        person.joints_world[:, :, 2] += dz[:, None]
        person.transl_world[:, 2] += dz
    # The lock keeps the 3D cue: moving the whole body against every foot the picture holds planted
    # took it off the person in the picture (rendered orbit: reprojection 5.5 -> 7.3% of the box).
    lock_planted_feet(person, fps)
    if stance is None:
        person.contacts = foot_contacts(person.joints_world, frames, fps)
        return
    hold_planted_feet(person, stance)
    person.contacts = np.asarray(stance, bool).copy()


def lock_planted_feet(person: PersonTrack, fps: float) -> None:
    """In place: a planted foot does not slide. Wherever a foot is in contact on two consecutive
    frames (the slower one, if both are), the body moves horizontally against that foot's slide.
    Only the part of that correction that changes within about LOCK_WINDOW_S is kept (the drift
    over longer spans, and any steady trend, stay as the camera saw them), so the body stays on the
    person in the picture."""
    frames = person.frames
    contacts = foot_contacts(person.joints_world, frames, fps)
    speeds = np.where(contacts, foot_speeds(person.joints_world, frames, fps), np.inf)
    side = np.where(contacts.any(axis=1), np.argmin(speeds, axis=1), -1)
    feet = np.stack([person.joints_world[:, list(pair), :2].mean(axis=1) for pair in SIDES], axis=1)  # (M,2,2)
    offset = np.zeros((len(frames), 2))
    for run in frame_runs(frames):
        n = run.stop - run.start
        if n < 3:
            continue
        s, f, c = side[run], feet[run], contacts[run]
        i = np.arange(1, n)
        i = i[(s[i] >= 0) & c[i - 1, np.maximum(s[i], 0)]]       # the slower planted foot, planted before too
        step = np.zeros((n, 2))
        step[i] = -(f[i, s[i]] - f[i - 1, s[i]])
        # A monocular foot jitters along the viewing ray frame to frame. On the walking pexels clip,
        # locking without this smoothing made the projected root jump 3.6% of the width in one
        # frame; with it the jump is 0.5%, and 23% of frames have a planted foot (13% unlocked).
        o = gaussian_filter1d(np.cumsum(step, axis=0), LOCK_SMOOTHING_FRAMES, axis=0, mode="nearest")
        t = np.arange(n)
        o -= np.polyval(np.polyfit(t, o, 1), t[:, None])
        o -= gaussian_filter1d(o, LOCK_WINDOW_S * fps, axis=0, mode="nearest")
        offset[run] = o
    person.joints_world[:, :, :2] += offset[:, None]
    person.transl_world[:, :2] += offset


def check_consistency(person: PersonTrack) -> float:
    """Largest distance between the stored world joints and FK of the stored parameters."""
    joints, _ = forward_kinematics(person.rest_joints, person.rotations, person.transl_world)
    return float(np.abs(joints - person.joints_world).max())


def lowest_soles(joints_world: np.ndarray):
    """Per frame, the foot joint (ankle or toe) whose sole is lowest: (its joint index (M,), its
    position (M,3), its height above the sole (M,))."""
    feet = np.array(list(ABOVE_SOLE))
    offsets = np.array([ABOVE_SOLE[j] for j in feet])
    lowest = np.argmin(joints_world[:, feet, 2] - offsets, axis=1)
    return feet[lowest], joints_world[np.arange(len(lowest)), feet[lowest]], offsets[lowest]


def _lowest_sole_points(joints_world: np.ndarray) -> np.ndarray:
    """(M,3): each frame's lowest sole point."""
    _, position, offset = lowest_soles(joints_world)
    return position - np.outer(offset, [0.0, 0.0, 1.0])


def floor_slope_along_feet(joints_world: np.ndarray, min_length_m: float = 2.0, threshold_m: float = 0.04,
                           min_points: int = 12) -> np.ndarray | None:
    """The floor's up from feet along a line (people at different distances straight ahead, one
    walking away): the tilt along that line, none across it. A camera pitched down and taken as level
    puts far feet above near ones (a street clip: 0.6 m below the floor at 4 m, 0.4 m above at 13 m).
    Returns the unit up, or None where the feet span less than `min_length_m` or no line holds 30% of them."""
    pts = _lowest_sole_points(joints_world)
    if len(pts) < min_points:
        return None
    xy = pts[:, :2] - pts[:, :2].mean(axis=0)
    _, _, vt = np.linalg.svd(xy, full_matrices=False)
    along = vt[0]
    s = xy @ along
    if np.ptp(s) < min_length_m:
        return None
    z = pts[:, 2]
    best, best_count = None, 0
    for i in range(len(s)):           # a line through every pair far enough apart
        for j in range(i + 1, len(s)):
            if abs(s[j] - s[i]) < 0.25 * min_length_m:
                continue
            slope = (z[j] - z[i]) / (s[j] - s[i])
            count = int(np.count_nonzero(np.abs(z - z[i] - slope * (s - s[i])) < threshold_m))
            if count > best_count:
                best, best_count = (slope, z[i] - slope * s[i]), count
    if best is None or best_count < 0.3 * len(s):
        return None
    inliers = np.abs(z - best[1] - best[0] * s) < threshold_m
    slope = np.polyfit(s[inliers], z[inliers], 1)[0]
    up = np.array([-slope * along[0], -slope * along[1], 1.0])
    return up / np.linalg.norm(up)


def floor_from_feet(joints_world: np.ndarray, min_spread_m: float = 0.25, threshold_m: float = 0.04,
                    iterations: int = 300, rng=None):
    """Fit the floor plane to the lowest sole of every frame (the person walks on it).

    Returns (unit normal pointing up, offset d with n.x + d = 0) or None when the feet do not
    cover enough of the floor to fix its tilt.
    """
    rng = rng or np.random.default_rng(0)
    pts = _lowest_sole_points(joints_world)
    if len(pts) < 20:
        return None
    spread = np.linalg.svd(pts[:, :2] - pts[:, :2].mean(0), compute_uv=False) / np.sqrt(len(pts))
    if spread[1] * 2 < min_spread_m:
        return None
    best, best_count = None, 0
    for _ in range(iterations):
        sample = pts[rng.choice(len(pts), 3, replace=False)]
        n = np.cross(sample[1] - sample[0], sample[2] - sample[0])
        if np.linalg.norm(n) < 1e-9:
            continue
        n /= np.linalg.norm(n)
        n = n if n[2] > 0 else -n
        if n[2] < np.cos(np.radians(45)):
            continue
        d = -n @ sample[0]
        count = int(np.count_nonzero(np.abs(pts @ n + d) < threshold_m))
        # Among planes that hold as many feet, the least tilted: people standing still put their feet
        # at a few spots, and any three spots make a plane (four people: one 25 degrees off).
        if count > best_count or (count == best_count and n[2] > best[0][2]):
            best, best_count = (n, d), count
    if best is None or best_count < 0.3 * len(pts):
        return None
    n, d = best
    inl = pts[np.abs(pts @ n + d) < threshold_m]
    c = inl.mean(0)
    _, _, vt = np.linalg.svd(inl - c)
    n = vt[-1] if vt[-1][2] > 0 else -vt[-1]
    return n, -float(n @ c)
