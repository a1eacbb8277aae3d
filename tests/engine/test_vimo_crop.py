"""VIMO's crop against an independent reimplementation of TRAM's three rules (integer window with zero
padding, scikit-image resize semantics, truncation to uint8), and against scikit-image when installed."""

import numpy as np
import pytest

from tram_engine.body.vimo.crops import IMAGENET_MEAN, IMAGENET_STD, crop


def _grey_levels(normalised: np.ndarray) -> np.ndarray:
    return np.round((normalised.transpose(1, 2, 0) * IMAGENET_STD + IMAGENET_MEAN) * 255.0)


def _mirror(index: np.ndarray, n: int) -> np.ndarray:
    """numpy 'reflect' indexing (d c b | a b c d), skimage's mode='reflect'."""
    if n == 1:
        return np.zeros_like(index)
    period = 2 * (n - 1)
    index = np.abs(index) % period
    return np.where(index >= n, period - index, index)


def _blur_axis(a: np.ndarray, sigma: float, axis: int) -> np.ndarray:
    if sigma <= 0:
        return a
    radius = int(4.0 * sigma + 0.5)
    taps = np.arange(-radius, radius + 1)
    weights = np.exp(-0.5 * taps ** 2 / sigma ** 2)
    weights /= weights.sum()
    n = a.shape[axis]
    out = np.zeros_like(a)
    for tap, w in zip(taps, weights):
        out += w * np.take(a, _mirror(np.arange(n) + tap, n), axis=axis)
    return out


def _linear_axis(a: np.ndarray, size: int, axis: int) -> np.ndarray:
    n = a.shape[axis]
    src = (np.arange(size) + 0.5) * (n / size) - 0.5        # pixel edges aligned, not centres
    lo = np.floor(src).astype(int)
    t = (src - lo).reshape([-1 if d == axis else 1 for d in range(a.ndim)])
    return (1 - t) * np.take(a, _mirror(lo, n), axis=axis) + t * np.take(a, _mirror(lo + 1, n), axis=axis)


def reference_crop(rgb: np.ndarray, centre, scale: float, size: int) -> np.ndarray:
    h = 200 * scale + 1e-6
    x0, x1 = int(centre[0] - h / 2), int(centre[0] + h / 2)
    y0, y1 = int(centre[1] - h / 2), int(centre[1] + h / 2)
    window = np.zeros((y1 - y0, x1 - x0, 3))
    for y in range(y0, y1):                                  # rule 1: whole pixels, zero outside
        for x in range(x0, x1):
            if 0 <= y < rgb.shape[0] and 0 <= x < rgb.shape[1]:
                window[y - y0, x - x0] = rgb[y, x]
    out = window
    shrinking = window.shape[0] > size or window.shape[1] > size
    for axis in (0, 1):                                      # rule 2: blur if shrinking, then resize
        if shrinking:
            out = _blur_axis(out, max(0.0, (window.shape[axis] / size - 1) / 2), axis)
        out = _linear_axis(out, size, axis)
    return out.astype(np.uint8)                              # rule 3: truncation


def _textured_image(seed: int, shape=(360, 480)) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = rng.integers(0, 256, (*shape, 3)).astype(np.float64)
    for _ in range(2):                                       # some structure, some hard edges
        img = 0.5 * img + 0.25 * (np.roll(img, 1, 0) + np.roll(img, 1, 1))
    img[100:140, 200:260] = (250, 10, 128)
    return np.clip(img * 1.6 - 100, 0, 255).astype(np.uint8)


CASES = [((240.0, 180.0), 1.5), ((10.3, 300.7), 1.37), ((470.0, 20.0), 0.9), ((240.5, 180.5), 0.61),
         ((120.2, 150.9), 3.1), ((239.7, 181.2), 1.2805)]


@pytest.mark.parametrize("centre,scale", CASES)
def test_crop_follows_the_three_official_rules(centre, scale):
    bgr = _textured_image(0)
    expected = reference_crop(bgr[..., ::-1], centre, scale, 256).astype(np.float64)
    diff = np.abs(_grey_levels(crop(bgr, centre, scale)) - expected)
    assert diff.mean() <= 0.2, (diff.mean(), diff.max())


def test_the_window_snaps_to_whole_pixels_and_truncates():
    img = np.zeros((100, 120, 3), np.uint8)
    img[40:60, 50:70] = (0, 0, 255)                          # a red square (BGR) at x, y 50..69, 40..59
    # h = 40 + 1e-6: the window is [int(39.9999995), int(80.0000005)) = [39, 80), 41 px for 40 px
    out = _grey_levels(crop(img, (60, 50), 40 / 200, size=41))
    ys, xs = np.nonzero(out[..., 0] > 0)
    assert (xs.min(), xs.max(), ys.min(), ys.max()) == (11, 30, 11, 30)
    assert out[..., 0].max() == 255 and out[..., 2].max() == 0   # BGR turned into RGB
    # 2 px -> 4 px: window [int(-5e-7), int(2.0000005)) = [0, 2); samples at -0.25, 0.25, 0.75, 1.25
    # (edges aligned), mirrored at the border, 63.75 and 191.25 truncated
    two = np.zeros((2, 2, 3), np.uint8)
    two[:, 1] = 255
    row = _grey_levels(crop(two, (1.0, 1.0), 2 / 200, size=4))[0, :, 0]
    assert row.tolist() == [63, 63, 191, 191]


def test_outside_the_image_is_zero():
    img = np.full((50, 60, 3), 200, np.uint8)
    corner = crop(img, (0, 0), 40 / 200, size=40)
    np.testing.assert_allclose(corner[:, 0, 0], -IMAGENET_MEAN / IMAGENET_STD, atol=1e-6)
    assert _grey_levels(corner)[-1, -1, 0] == 200


@pytest.mark.parametrize("centre,scale", CASES[:3])
def test_crop_equals_scikit_image_when_it_is_installed(centre, scale):
    transform = pytest.importorskip("skimage.transform")
    bgr = _textured_image(1)
    rgb = bgr[..., ::-1]
    h = 200 * scale + 1e-6
    x0, x1 = int(centre[0] - h / 2), int(centre[0] + h / 2)
    y0, y1 = int(centre[1] - h / 2), int(centre[1] + h / 2)
    padded = np.zeros((rgb.shape[0] + 2 * 400, rgb.shape[1] + 2 * 400, 3))
    padded[400:-400, 400:-400] = rgb
    window = padded[y0 + 400:y1 + 400, x0 + 400:x1 + 400]
    expected = transform.resize(window, (256, 256)).astype(np.uint8)
    np.testing.assert_array_equal(_grey_levels(crop(bgr, centre, scale)), expected)
