"""Cameras that mostly rotate (pan, tilt, a handheld camera held in place) and cameras that zoom.

A rotating camera sees every point through one homography per frame pair, H = K R K^-1, whatever
its depth, so SfM finds no parallax and invents a translation from noise (a panning camera came
out flying at 6-150 m/s). The test: fit a homography to the background tracks between keyframes;
when the points' distance from it is a small share of how far they moved (no parallax), the
camera is rotation-dominant. Then the rotations are fitted to the tracked rays with the centre
held, the focal is the one that makes every K^-1 H K a rotation, and a zoom shows as a scale
K2 K1^-1 that no rotation explains.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

PARALLAX_RATIO = 0.05         # off-homography residual over track motion: translation keeps it, rotation shrinks it
SPAN = 2                      # pairs two keyframes apart: twice the baseline, so rotation and translation separate
MIN_MOTION_PX = 3.0           # a pair whose tracks moved less (at 640 px) says nothing about parallax
ZOOM_FACTOR = 1.15            # a focal change larger than this over the clip is a zoom (a handheld step reads 1.09)
# Where the focal search looks (horizontal). Down to 5 degrees: a broadcast camera on a rugby match
# fitted best below the old 20 and fell back to a 53 degree default, four times too wide.
FOV_RANGE_DEG = (5.0, 120.0)
ROTATION_FOCAL_TOLERANCE = 0.25   # a focal whose median residual is this much above the least still fits
MIN_TRACKS = 20
PERCENTILE = 80               # a near object over a fifth of the background still counts as parallax


@dataclass
class PairMotion:
    a: int
    b: int
    H: np.ndarray             # b <- a, processing pixels
    motion_px: float          # track displacement (its PERCENTILE)
    parallax_px: float        # distance of the tracks from the homography (its PERCENTILE)
    inliers: int
    points_a: np.ndarray = None   # (n,2) the homography's inlier tracks in a and b
    points_b: np.ndarray = None


@dataclass
class MotionAnalysis:
    label: str                        # "rotation" or "general"
    pairs: list = field(default_factory=list)
    rotation_share: float = 0.0
    median_parallax_px: float = 0.0
    parallax_ratio: float = 0.0       # median over informative pairs of parallax / motion


def _track(a: np.ndarray, b: np.ndarray, mask_a: np.ndarray | None):
    allowed = None if mask_a is None else (mask_a == 0).astype(np.uint8) * 255
    pts = cv2.goodFeaturesToTrack(a, maxCorners=600, qualityLevel=0.005, minDistance=max(4, a.shape[1] // 100),
                                  mask=allowed, blockSize=7)
    if pts is None or len(pts) < MIN_TRACKS:
        return None, None
    nxt, status, _ = cv2.calcOpticalFlowPyrLK(a, b, pts, None, winSize=(21, 21), maxLevel=4)
    back, status_back, _ = cv2.calcOpticalFlowPyrLK(b, a, nxt, None, winSize=(21, 21), maxLevel=4)
    round_trip = np.linalg.norm((back - pts).reshape(-1, 2), axis=1)
    ok = (status.ravel() == 1) & (status_back.ravel() == 1) & (round_trip < 0.5)
    if ok.sum() < MIN_TRACKS:
        return None, None
    return pts.reshape(-1, 2)[ok], nxt.reshape(-1, 2)[ok]


def pair_motion(a: np.ndarray, b: np.ndarray, mask_a=None, ia: int = 0, ib: int = 1) -> PairMotion | None:
    p, q = _track(a, b, mask_a)
    if p is None:
        return None
    H, inl = cv2.findHomography(p, q, cv2.RANSAC, 2.0, maxIters=2000, confidence=0.999)
    if H is None:
        return None
    proj = cv2.perspectiveTransform(p[None], H)[0]
    residual = np.linalg.norm(proj - q, axis=1)
    keep = inl.ravel() > 0
    return PairMotion(ia, ib, H, float(np.percentile(np.linalg.norm(q - p, axis=1), PERCENTILE)),
                      float(np.percentile(residual, PERCENTILE)), int(keep.sum()), p[keep], q[keep])


def analyse(grays, masks, keyframes, ratio: float = PARALLAX_RATIO, span: int = SPAN) -> MotionAnalysis:
    """Pairs of keyframes `span` apart; the clip is rotation-dominant when the median informative
    pair's parallax is a small share of its motion. A handheld camera held in place counts: its few
    centimetres of travel are no parallax SfM could use."""
    width_scale = grays[0].shape[1] / 640.0
    pairs = []
    span = min(span, max(1, len(keyframes) - 1))
    for a, b in zip(keyframes, keyframes[span:]):
        pm = pair_motion(grays[a], grays[b], None if masks is None else masks[a], a, b)
        if pm is not None:
            pairs.append(pm)
    informative = [p for p in pairs if p.motion_px >= MIN_MOTION_PX * width_scale]
    if not informative:
        return MotionAnalysis("general", pairs)
    ratios = np.array([p.parallax_px / p.motion_px for p in informative])
    median_ratio = float(np.median(ratios))
    return MotionAnalysis("rotation" if median_ratio <= ratio else "general", pairs, float(np.mean(ratios <= ratio)),
                          float(np.median([p.parallax_px for p in informative])), median_ratio)


def _K(f: float, size) -> np.ndarray:
    w, h = size
    return np.array([[f, 0, w / 2.0], [0, f, h / 2.0], [0, 0, 1.0]])


def _normalised(H: np.ndarray, K: np.ndarray) -> np.ndarray:
    M = np.linalg.inv(K) @ H @ K
    return M / np.cbrt(np.linalg.det(M))


def rotation_residual(H: np.ndarray, K: np.ndarray) -> float:
    """How far K^-1 H K is from a rotation (0 for a pure rotation with this K)."""
    M = _normalised(H, K)
    return float(np.linalg.norm(M.T @ M - np.eye(3)))


def nearest_rotation(M: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(M)
    R = U @ Vt
    return R if np.linalg.det(R) > 0 else U @ np.diag([1, 1, -1]) @ Vt


@dataclass
class FocalFit:
    """The focal (pixels) that makes the homographies most nearly rotations, and the focals around it
    that do within ROTATION_FOCAL_TOLERANCE as well (its uncertainty); low_open / high_open: the
    search's shortest / longest focal still fits, so the lens could be wider / longer still."""
    focal: float
    low: float
    high: float
    low_open: bool = False
    high_open: bool = False


def focal_from_homographies(Hs, size, fov_range=FOV_RANGE_DEG) -> FocalFit | None:
    """The focal (fx = fy) that makes every K^-1 H K most nearly a rotation, searched over the
    horizontal field of view range; None when the rotations are too small to tell or the best focal
    lies outside the range."""
    w = size[0]
    Hs = [H for H in Hs if rotation_angle(H, _K(w, size)) > np.radians(0.5)]
    if len(Hs) < 2:
        return None
    lo, hi = (0.5 * w / np.tan(np.radians(d) / 2) for d in (fov_range[1], fov_range[0]))
    grid = np.geomspace(lo, hi, 160)

    def cost(f):
        return np.median([rotation_residual(H, _K(f, size)) for H in Hs])

    costs = np.array([cost(f) for f in grid])
    k = int(np.argmin(costs))
    if k in (0, len(grid) - 1):
        return None
    a, b = grid[k - 1], grid[k + 1]
    for _ in range(30):                 # golden-section refinement between the grid neighbours
        m1, m2 = a + 0.382 * (b - a), a + 0.618 * (b - a)
        a, b = (a, m2) if cost(m1) < cost(m2) else (m1, b)
    # The focals around the best whose residual stays within the tolerance of the least one, and at
    # least the grid step either side (noiseless homographies fit one focal alone).
    fits = costs <= (1 + ROTATION_FOCAL_TOLERANCE) * costs[k]
    i, j = k - 1, k + 1
    while i > 0 and fits[i - 1]:
        i -= 1
    while j < len(grid) - 1 and fits[j + 1]:
        j += 1
    return FocalFit(float(0.5 * (a + b)), float(grid[i]), float(grid[j]), i == 0, j == len(grid) - 1)


def rotation_angle(H: np.ndarray, K: np.ndarray) -> float:
    R = nearest_rotation(_normalised(H, K))
    return float(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))


def with_focal_scaled(K: np.ndarray, s: float) -> np.ndarray:
    out = K.copy()
    out[0, 0] *= s
    out[1, 1] *= s
    return out


def zoom_factor(H: np.ndarray, K: np.ndarray) -> float:
    """Focal ratio s = f_b / f_a of H = K_b R K_a^-1 (same principal point): K_a^-1 K_b = diag(s, s, 1),
    so K_a^-1 H K_a = diag(s, s, 1) R has singular values proportional to (s, s, 1)."""
    sv = np.linalg.svd(np.linalg.inv(K) @ H @ K, compute_uv=False)     # descending
    if sv[0] / sv[1] < sv[1] / sv[2]:          # (s, s, 1): zooming in
        return float(np.sqrt(sv[0] * sv[1]) / sv[2])
    return float(np.sqrt(sv[1] * sv[2]) / sv[0])   # (1, s, s): zooming out


def _bearings(uv: np.ndarray, K: np.ndarray) -> np.ndarray:
    rays = np.c_[uv, np.ones(len(uv))] @ np.linalg.inv(K).T
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def _rotation_between_rays(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The rotation R minimising sum |R a_i - b_i|^2 (Kabsch): exact for a turning camera."""
    U, _, Vt = np.linalg.svd(b.T @ a)
    return U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt


def relative_rotation(pm: PairMotion, K_a: np.ndarray, K_b: np.ndarray) -> np.ndarray:
    """Rotation from camera a to camera b (x_b ~ K_b R K_a^-1 x_a), fitted to the inlier rays."""
    return _rotation_between_rays(_bearings(pm.points_a, K_a), _bearings(pm.points_b, K_b))


def chain_rotations(grays, masks, K: np.ndarray, keyframes=None, reporter=None):
    """The first camera as the world: camera-to-world rotations (F,3,3) for a fixed focal, the same
    for a focal that follows the zoom, the focal ratio of each frame to frame 0, and (F,) bool
    measured (False: held from the frame before). Keyframes are chained one to the next and every
    other frame is measured from the keyframe before it, so the error adds up once per keyframe,
    not once per frame."""
    n = len(grays)
    anchors = sorted(set(keyframes or range(n)) | {0})
    fixed, zoomed = np.tile(np.eye(3), (n, 1, 1)), np.tile(np.eye(3), (n, 1, 1))
    measured = np.ones(n, bool)
    zoom = np.ones(n)

    def step(a: int, b: int) -> bool:
        pm = pair_motion(grays[a], grays[b], None if masks is None else masks[a], a, b)
        if pm is None or pm.inliers < MIN_TRACKS:
            return False
        zoom[b] = zoom[a] * zoom_factor(pm.H, with_focal_scaled(K, zoom[a]))
        fixed[b] = fixed[a] @ relative_rotation(pm, K, K).T
        zoomed[b] = zoomed[a] @ relative_rotation(pm, with_focal_scaled(K, zoom[a]), with_focal_scaled(K, zoom[b])).T
        return True

    def hold(a: int, b: int) -> None:
        fixed[b], zoomed[b], zoom[b], measured[b] = fixed[a], zoomed[a], zoom[a], False

    for a, b in zip(anchors, anchors[1:] + [n - 1]):
        for i in range(a + 1, b + 1):          # up to and with the next keyframe, each from keyframe a
            if not step(a, i) and not step(i - 1, i):
                hold(i - 1, i)
        if reporter is not None:
            reporter.progress("camera", b + 1, n, "rotation")
    return fixed, zoomed, zoom, measured
