"""Rotation-dominant and zooming cameras, on images made by exact homographies: a rotating camera
sees a distant textured plane through K R K^-1; a translating one sees two planes at different
depths through their plane homographies (parallax)."""

import cv2
import numpy as np
import pytest

from tram_engine.camera.rotation import (
    analyse, chain_rotations, focal_from_homographies, rotation_residual, with_focal_scaled, zoom_factor,
)
from tram_engine.geometry import axis_angle_to_matrix

W, H, F = 640, 360, 500.0
K = np.array([[F, 0, W / 2], [0, F, H / 2], [0, 0, 1.0]])
K_BASE = np.array([[F, 0, 1000], [0, F, 600], [0, 0, 1.0]])


@pytest.fixture(scope="module")
def texture():
    rng = np.random.default_rng(0)
    return cv2.GaussianBlur((rng.random((1200, 2000)) * 255).astype(np.uint8), (0, 0), 2.0)


def _rotating(texture, n=30, zoom_per_frame=1.0):
    frames, rotations, focals = [], [], []
    for k in range(n):
        R = axis_angle_to_matrix(np.array([0.002 * k, 0.01 * k, 0.001 * k]))   # world -> camera k
        Kk = with_focal_scaled(K, zoom_per_frame ** k)
        frames.append(cv2.warpPerspective(texture, Kk @ R @ np.linalg.inv(K_BASE), (W, H)))
        rotations.append(R)
        focals.append(Kk[0, 0])
    return frames, rotations, np.array(focals)


def _angle_deg(A, B):
    return float(np.degrees(np.arccos(np.clip((np.trace(A @ B) - 1) / 2, -1, 1))))


def test_a_panning_camera_is_rotation_dominant_and_its_rotations_and_focal_come_back(texture):
    frames, rotations, _ = _rotating(texture)
    motion = analyse(frames, None, list(range(0, 30, 5)))
    assert motion.label == "rotation" and motion.rotation_share == 1.0
    fixed, _, zoom, measured = chain_rotations(frames, None, K)
    assert measured.all()
    assert max(_angle_deg(fixed[k], rotations[k]) for k in range(30)) < 0.1     # camera-to-world vs world-to-camera
    assert np.abs(zoom - 1).max() < 0.005
    fit = focal_from_homographies([p.H for p in motion.pairs], (W, H))
    assert fit.focal == pytest.approx(F, rel=0.02)
    assert fit.low <= F <= fit.high and fit.high / fit.low < 1.5 and not (fit.low_open or fit.high_open)


def test_a_telephoto_pan_is_measured_below_twenty_degrees(texture):
    """A long lens (14 degrees across) turning: the old search stopped at 20 degrees and gave up."""
    focal = 2500.0
    K_long = np.array([[focal, 0, W / 2], [0, focal, H / 2], [0, 0, 1.0]])
    frames = [cv2.warpPerspective(texture, K_long @ axis_angle_to_matrix(np.array([0.0008 * k, 0.0025 * k, 0.0004 * k]))
                                  @ np.linalg.inv(np.array([[focal, 0, 1000], [0, focal, 600], [0, 0, 1.0]])), (W, H))
              for k in range(30)]
    motion = analyse(frames, None, list(range(0, 30, 5)))
    assert motion.label == "rotation"
    fit = focal_from_homographies([p.H for p in motion.pairs], (W, H))
    assert fit is not None and fit.focal == pytest.approx(focal, rel=0.05)
    assert fit.low <= focal <= fit.high


def test_a_translating_camera_with_depth_is_general_motion(texture):
    frames = []
    for k in range(30):
        t = np.array([0.01 * k, 0, 0])
        image = np.zeros((H, W), np.uint8)
        for depth, rows in ((30.0, slice(0, H)), (2.0, slice(H // 2, H))):
            plane = K @ (np.eye(3) - np.outer(t, [0, 0, 1.0 / depth])) @ np.linalg.inv(K_BASE)
            image[rows] = cv2.warpPerspective(texture, plane, (W, H))[rows]
        frames.append(image)
    motion = analyse(frames, None, list(range(0, 30, 5)))
    assert motion.label == "general" and motion.parallax_ratio > 0.2


def test_a_zoom_is_measured(texture):
    frames, rotations, focals = _rotating(texture, n=20, zoom_per_frame=1.01)
    _, zoomed, zoom, _ = chain_rotations(frames, None, K)
    assert zoom[-1] == pytest.approx(focals[-1] / F, rel=0.01)
    assert max(_angle_deg(zoomed[k], rotations[k]) for k in range(20)) < 0.2


def test_the_camera_stage_gives_a_zoom_its_focal_per_frame(texture):
    from tram_engine.camera import lite

    frames, _, focals = _rotating(texture, n=20, zoom_per_frame=1.01)
    est = lite.estimate([cv2.cvtColor(f, cv2.COLOR_GRAY2BGR) for f in frames], intrinsics=[F, F, W / 2, H / 2])
    assert est.stats["motion_class"] == "rotation+zoom"
    np.testing.assert_allclose(est.focal_scale, focals / F, rtol=0.01)
    np.testing.assert_allclose(est.intrinsics_at([19])[0, :2], [focals[-1]] * 2, rtol=0.01)


def test_homography_algebra():
    R = axis_angle_to_matrix(np.array([0.05, -0.1, 0.02]))
    Hm = K @ R @ np.linalg.inv(K)
    assert rotation_residual(Hm, K) < 1e-9
    assert rotation_residual(Hm, np.diag([2, 2, 1.0]) @ K) > 1e-3       # the wrong focal is not a rotation
    assert zoom_factor(with_focal_scaled(K, 1.2) @ R @ np.linalg.inv(K), K) == pytest.approx(1.2)
    assert zoom_factor(with_focal_scaled(K, 0.8) @ R @ np.linalg.inv(K), K) == pytest.approx(0.8)
    assert focal_from_homographies([Hm], (W, H)) is None                  # one pair cannot fix the focal
