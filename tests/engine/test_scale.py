import numpy as np
import pytest

from tram_engine.scale import estimate_scale, gmof, keyframe_scale


def test_gmof_values():
    assert gmof(np.array(0.0)) == 0
    assert gmof(np.array(0.5), 0.5) == pytest.approx(0.125)   # sigma^2 x^2 / (sigma^2 + x^2) = .0625/.5
    assert gmof(np.array(1e6), 0.5) == pytest.approx(0.25)     # saturates at sigma^2


def test_exact_scale_from_clean_depth(rng):
    slam = rng.uniform(0.5, 3.0, size=(60, 80))
    assert keyframe_scale(2.5 * slam, slam) == pytest.approx(2.5, rel=1e-6)


def test_robust_to_outliers_humans_and_far_pixels(rng):
    slam = rng.uniform(0.2, 2.0, size=5000)
    metric = 3.0 * slam * rng.normal(1.0, 0.02, size=slam.shape)
    outliers = rng.uniform(size=slam.shape) < 0.2
    metric[outliers] = rng.uniform(0.1, 9.9, size=outliers.sum())
    human = np.zeros(slam.shape, bool)
    human[:1000] = True
    metric[:1000] = 0.3          # a person close to the camera, wrong for the background scale
    far = slam > 1.9
    metric[far] = 50.0           # sky or far range beyond 10 m
    s = keyframe_scale(metric, slam, human)
    assert s == pytest.approx(3.0, rel=0.02)
    naive = float(np.median(metric / slam))
    assert abs(naive / 3.0 - 1) > abs(s / 3.0 - 1)


def test_too_few_pixels_gives_none_and_median_over_keyframes(rng):
    slam = rng.uniform(0.5, 2.0, size=100)
    assert keyframe_scale(np.zeros(100), slam) is None
    samples = [(0, 2.0 * slam, slam, None), (5, 2.2 * slam, slam, None), (9, 9.0 * slam[:5], slam[:5], None),
               (12, 2.1 * slam, slam, None)]
    est = estimate_scale(samples, "depth:test")
    assert est.scale == pytest.approx(2.1, rel=1e-6)   # median of 2.0, 2.2, 2.1 (one keyframe unusable)
    assert est.used_keyframes == 3 and est.per_keyframe[2] == (9, None)
    with pytest.raises(ValueError, match="no keyframe had enough pixels"):
        estimate_scale([(0, np.zeros(10), slam[:10], None)], "x")


def test_shape_mismatch_is_named():
    with pytest.raises(ValueError, match="metric_depth"):
        keyframe_scale(np.ones(5), np.ones(6))
