"""Camera and lite-pipeline goals on the full-size rendered walk-along scene (240 frames, 640x360).

Renders once per machine (5-20 min on 2 cores, then cached by settings hash); the runs take a few minutes.
The rendered pan is in test_camera_lite.py (the tiny scene there, the full-size one marked slow).
"""

import numpy as np
import pytest

from conftest import rendered
from tram_engine.bench import Scene, bench_pipeline
from tram_engine.camera import estimate_camera, keyframe_map, lite
from tram_engine.camera.pipeline import apply_depth_scale
from tram_engine.metrics.camera import ate, scale_error_percent

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def walk():
    return rendered(Scene("walk-along", "walk-along", 240, 640, 360), with_inputs=True)


def test_masked_camera_is_accurate_whatever_the_seed(walk):
    """COLMAP's incremental mapper distorts this scene's map from seed 0 (0.2 m off at about 1.1 px;
    one thread makes each seed repeatable); the global map, the default, is right from every seed."""
    gt, frames, masks = walk
    K = gt.intrinsics
    incremental = lite.estimate(frames, masks, intrinsics=K, options=lite.LiteOptions(mapper="incremental", threads=1))
    assert ate(incremental.t, gt.cam_T)["rmse"] > 0.1
    for seed in (0, 1, 2):
        est = lite.estimate(frames, masks, intrinsics=K, options=lite.LiteOptions(seed=seed, threads=1))
        assert est.valid.all() and len(est.t) == 240          # every frame has a measured pose
        assert ate(est.t, gt.cam_T)["rmse"] <= 0.005, seed
        assert est.stats["mapper"] == "global" and est.stats["maps"] == 1
    # the bent map reprojects far worse than the global map of the same keyframes
    assert incremental.stats["reprojection_px"] > keyframe_map.DISTORTED_OVER_GLOBAL * est.stats["reprojection_px"]
    # The scale module on a verified map: the scene's true depth on the keyframes SfM shares with it.
    apply_depth_scale(est, gt.depth_by_frame(), masks, "depth:ground-truth")
    assert scale_error_percent(est.t, gt.cam_T) <= 3.0


def test_focal_length_found_within_5_percent(walk):
    gt, frames, masks = walk
    est = estimate_camera(frames, masks)
    assert est.focal_source == "estimated:bundle-adjustment"
    assert abs(est.intrinsics[0] / gt.K[0, 0] - 1) <= 0.05


def test_lite_pipeline_rte_and_scale(walk):
    gt, _, _ = walk
    row = bench_pipeline(gt)[0]
    assert row["detected"] >= 0.95
    assert row["rte_pct"] <= 5.0
    assert row["scale_error_pct"] <= 10.0
    assert np.isfinite(row["w_mpjpe100_mm"]) and np.isfinite(row["foot_sliding_mm"])
