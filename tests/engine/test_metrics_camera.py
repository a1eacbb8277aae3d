import numpy as np
import pytest
from helpers.synthetic import random_rotations

from tram_engine.geometry import rz
from tram_engine.metrics.camera import (
    ate,
    ate_s,
    camera_metrics,
    relative_rotation_error,
    scale_error_percent,
)

# A unit square in z = 0: centroid (0.5, 0.5, 0), every corner sqrt(0.5) from it.
SQUARE = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
STAT_KEYS = {"rmse", "mean", "median", "std", "min", "max", "scale"}


def _path(rng, n=40):
    return np.cumsum(rng.normal(size=(n, 3)), axis=0)


def test_identical_inputs_give_zero(rng):
    t = _path(rng)
    R = random_rotations(rng, (len(t),))
    out = camera_metrics(R, t, R, t)
    assert set(out) == {"ate", "ate_s", "scale_error_pct", "rre_deg_mean", "rre_deg_max", "num_frames"}
    assert set(out["ate"]) == STAT_KEYS and set(out["ate_s"]) == STAT_KEYS
    assert out["ate"]["rmse"] == pytest.approx(0, abs=1e-9)
    assert out["ate_s"]["max"] == pytest.approx(0, abs=1e-9)
    assert out["scale_error_pct"] == pytest.approx(0, abs=1e-9)
    assert out["rre_deg_mean"] == pytest.approx(0, abs=1e-9) and out["rre_deg_max"] == pytest.approx(0, abs=1e-9)
    assert out["num_frames"] == 40


def test_similarity_copy_ate_zero_and_ate_s_analytic(rng):
    # est = 2 * G @ gt + c. Sim(3) undoes it exactly (scale 0.5). SE(3) can only rotate and shift:
    # the best rigid fit puts the doubled square on the same centroid, so every corner is
    # |2 (g - mu) - (g - mu)| = |g - mu| = sqrt(0.5) off.
    G = random_rotations(rng, ())
    est = 2.0 * SQUARE @ G.T + np.array([3.0, -1.0, 2.0])
    sim3 = ate(est, SQUARE)
    assert sim3["rmse"] == pytest.approx(0, abs=1e-9) and sim3["scale"] == pytest.approx(0.5)
    se3 = ate_s(est, SQUARE)
    for key in ("rmse", "mean", "median", "min", "max"):
        assert se3[key] == pytest.approx(np.sqrt(0.5))
    assert se3["std"] == pytest.approx(0, abs=1e-9) and se3["scale"] == 1.0


def test_rigid_offset_is_removed_by_both_alignments(rng):
    gt = _path(rng)
    est = gt @ random_rotations(rng, ()).T + [5.0, 0, -2.0]
    assert ate_s(est, gt)["max"] == pytest.approx(0, abs=1e-9)
    sim3 = ate(est, gt)
    assert sim3["max"] == pytest.approx(0, abs=1e-9) and sim3["scale"] == pytest.approx(1.0)


def test_scale_error_definition():
    # s maps est onto gt: est 0.8x the truth -> s = 1.25 -> 25 %; est 1.25x the truth -> s = 0.8 -> 20 %.
    assert scale_error_percent(SQUARE / 1.25, SQUARE) == pytest.approx(25.0)
    assert scale_error_percent(1.25 * SQUARE, SQUARE) == pytest.approx(20.0)
    assert scale_error_percent(SQUARE + 7.0, SQUARE) == pytest.approx(0, abs=1e-9)


def test_relative_rotation_error_known_angles(rng):
    base = random_rotations(rng, ())
    gt_R = np.repeat(base[None], 4, axis=0)
    # est_i = base @ Rz(c_i): relative motions Rz(1), Rz(2), Rz(3) deg against the identity.
    est_R = np.stack([base @ rz(np.radians(c)) for c in (0.0, 1.0, 3.0, 6.0)])
    r1 = relative_rotation_error(est_R, gt_R)
    assert r1["mean"] == pytest.approx(2.0) and r1["max"] == pytest.approx(3.0)
    r2 = relative_rotation_error(est_R, gt_R, delta=2)  # pairs (0,2), (1,3): 3 and 5 deg
    assert r2["mean"] == pytest.approx(4.0) and r2["max"] == pytest.approx(5.0)
    # The error is symmetric in which of the two is the estimate.
    assert relative_rotation_error(gt_R, est_R)["max"] == pytest.approx(3.0)


def test_relative_rotation_error_ignores_global_rotation_and_resolves_small_angles(rng):
    gt_R = random_rotations(rng, (30,))
    G = random_rotations(rng, ())
    assert relative_rotation_error(G @ gt_R, gt_R)["max"] == pytest.approx(0, abs=1e-9)
    # 1e-6 deg is far below what arccos of the trace can resolve in float64.
    est_R = np.stack([gt_R[0], gt_R[1] @ rz(np.radians(1e-6))])
    assert relative_rotation_error(est_R, gt_R[:2])["mean"] == pytest.approx(1e-6, rel=1e-4)


def test_camera_metrics_combines_the_parts(rng):
    gt_t = _path(rng, 25)
    gt_R = random_rotations(rng, (25,))
    est_t = 1.5 * gt_t + rng.normal(scale=0.05, size=gt_t.shape)
    est_R = gt_R @ random_rotations(rng, (25,), max_angle=0.05)
    out = camera_metrics(est_R, est_t, gt_R, gt_t)
    assert out["ate"] == ate(est_t, gt_t) and out["ate_s"] == ate_s(est_t, gt_t)
    assert out["scale_error_pct"] == pytest.approx(scale_error_percent(est_t, gt_t))
    assert out["scale_error_pct"] == pytest.approx(100 * (1 - 1 / 1.5), abs=1.0)
    rre = relative_rotation_error(est_R, gt_R)
    assert (out["rre_deg_mean"], out["rre_deg_max"]) == (rre["mean"], rre["max"])
    assert out["ate"]["rmse"] < out["ate_s"]["rmse"]


def test_shape_errors_name_the_arguments(rng):
    with pytest.raises(ValueError, match=r"est_t has shape \(4, 3\) but gt_t has shape \(5, 3\)"):
        ate(np.zeros((4, 3)), np.zeros((5, 3)))
    with pytest.raises(ValueError, match=r"gt_t must have shape \(N,3\)"):
        ate_s(np.zeros((4, 3)), np.zeros((4, 2)))
    R = random_rotations(rng, (5,))
    with pytest.raises(ValueError, match=r"est_R has shape \(5, 3, 3\) but gt_R has shape \(4, 3, 3\)"):
        relative_rotation_error(R, R[:4])
    with pytest.raises(ValueError, match=r"est_R has shape \(5, 3, 3\) but est_t has shape \(4, 3\)"):
        camera_metrics(R, np.zeros((4, 3)), R, np.zeros((4, 3)))
    with pytest.raises(ValueError, match="delta"):
        relative_rotation_error(R, R, delta=0)
