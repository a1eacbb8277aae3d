"""Screen-fixed overlays (a scoreboard burned into a panning broadcast) are found and masked, and
nothing is masked where the camera does not move or the picture has no overlay."""

import cv2
import numpy as np
import pytest

from tram_engine.camera.overlay import screen_fixed_mask
from tram_engine.camera.rotation import analyse
from tram_engine.geometry import axis_angle_to_matrix

W, H, F = 640, 360, 500.0
K = np.array([[F, 0, W / 2], [0, F, H / 2], [0, 0, 1.0]])
K_BASE = np.array([[F, 0, 1000], [0, F, 600], [0, 0, 1.0]])
BOX = (slice(12, 52), slice(16, 236))          # rows, columns of the scoreboard


@pytest.fixture(scope="module")
def texture():
    rng = np.random.default_rng(1)
    return cv2.GaussianBlur((rng.random((1200, 2000)) * 255).astype(np.uint8), (0, 0), 2.0)


def _scoreboard(image):
    out = image.copy()
    out[BOX] = 30
    cv2.putText(out, "FRA 1 0 USA 72:20", (22, 42), cv2.FONT_HERSHEY_SIMPLEX, 0.7, 235, 2, cv2.LINE_AA)
    return out


def _panning(texture, n=20, per_frame=0.012, overlay=True, contrast=1.0):
    frames = []
    scene = (128 + contrast * (texture.astype(np.float32) - 128)).astype(np.uint8)
    for k in range(n):
        R = axis_angle_to_matrix(np.array([0.001 * k, per_frame * k, 0.0]))
        image = cv2.warpPerspective(scene, K @ R @ np.linalg.inv(K_BASE), (W, H))
        frames.append(_scoreboard(image) if overlay else image)
    return frames


def test_the_scoreboard_of_a_panning_camera_is_masked_and_little_else(texture):
    mask = screen_fixed_mask(_panning(texture))
    assert mask is not None
    inside = np.zeros((H, W), bool)
    inside[BOX] = True
    board = _scoreboard(np.zeros((H, W), np.uint8))
    edges = cv2.magnitude(cv2.Sobel(board, cv2.CV_32F, 1, 0), cv2.Sobel(board, cv2.CV_32F, 0, 1)) > 40
    assert mask[edges & inside].mean() > 0.98         # wherever a corner could be found on the board
    assert mask[inside].mean() > 0.8
    # The dilation reaches a few pixels past the box; the scene itself stays in.
    assert mask[~inside].mean() < 0.01


def test_with_the_scoreboard_masked_the_pan_is_rotation_again(texture):
    # A low-contrast scene (grass) beside a sharp scoreboard: most corners are the board's.
    frames = _panning(texture, contrast=0.5)
    keyframes = list(range(0, 20, 3))
    assert analyse(frames, None, keyframes).label == "general"      # the fixed corners read as parallax
    mask = screen_fixed_mask(frames)
    assert analyse(frames, [mask] * len(frames), keyframes).label == "rotation"


def test_no_overlay_no_mask(texture):
    assert screen_fixed_mask(_panning(texture, overlay=False)) is None


def test_a_still_camera_tells_nothing_so_nothing_is_masked(texture):
    assert screen_fixed_mask(_panning(texture, per_frame=0.0)) is None


def test_person_pixels_do_not_count_as_background_motion(texture):
    # A still camera with a moving person in front: the person's motion must not make the frozen
    # background look like an overlay.
    base = _panning(texture, n=1, overlay=False)[0]
    frames, masks = [], []
    for k in range(12):
        image = base.copy()
        mask = np.zeros((H, W), np.uint8)
        x = 60 + 40 * k
        image[60:340, x:x + 120] = np.roll(texture[:280, :120], 7 * k, axis=1)
        mask[60:340, x:x + 120] = 1
        frames.append(image)
        masks.append(mask)
    assert screen_fixed_mask(frames, masks) is None


def test_the_lite_camera_solves_a_pan_under_a_scoreboard_as_the_pan(texture):
    # Unmasked, the board's still corners outvote the faint scene and the pan reads as a still camera.
    from tram_engine.camera import lite

    frames = [cv2.cvtColor(f, cv2.COLOR_GRAY2BGR) for f in _panning(texture, n=30, contrast=0.5)]
    est = lite.estimate(frames, None, focal=F)
    assert est.stats["motion_class"] == "rotation" and est.stats["overlay_share"] > 0.02
    turned = np.degrees(np.arccos(np.clip((np.trace(est.R[0].T @ est.R[-1]) - 1) / 2, -1, 1)))
    truth = np.degrees(np.linalg.norm([0.001 * 29, 0.012 * 29]))
    assert turned == pytest.approx(truth, abs=0.5)
