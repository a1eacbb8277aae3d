"""The scale path fed by a depth backend, on a rendered scene (the CI walk-along, 48 frames).

The network is replaced by the scene's true depth with ZoeD_N-like errors (tram_engine.depth.standin);
the SLAM depth is the true depth divided by a known scale. The camera is scaled by the helper the
pipeline is to call (scale_camera_from_depth: keyframes stretched to TRAM's SLAM size, predicted in
batches, TRAM's estimator through the camera pipeline's apply_depth_scale). Rendered once per
machine and cached (tram_engine.synth).
"""

import cv2
import numpy as np
import pytest

from conftest import rendered
from tram_engine.bench import Scene, _frames
from tram_engine.camera.base import CameraEstimate
from tram_engine.depth.camera_scale import scale_camera_from_depth, slam_image_size
from tram_engine.depth.standin import Corruption, CorruptedTruthDepth
from tram_engine.metrics.camera import scale_error_percent

S_TRUE = 0.37          # metres per SLAM unit: slam depth = true depth / S_TRUE


@pytest.fixture(scope="module")
def scene():
    gt = rendered(Scene("tiny-walk", "walk-along", 48, 320, 180))
    return gt, _frames(gt.video)


def with_sky(gt, fraction=0.12):
    """Keyframe truth with the top rows opened to the sky: the rendered rooms are enclosed, and
    what the network and the SLAM do where there is no surface is part of what is checked."""
    depth = gt.depth.copy()
    depth[:, :int(fraction * depth.shape[1])] = 0
    return {int(k): d for k, d in zip(gt.keyframes, depth)}


def slam_estimate(gt, truth, size, far_slam_m=60.0):
    """A camera estimate in SLAM units with dense keyframe depth at the SLAM resolution; where
    there is no surface the SLAM sees far texture (a large depth), as DROID does for sky."""
    W0, H0 = gt.image_size
    w, h = size
    ys, xs = np.mgrid[0:h, 0:w]
    uv = np.stack([xs.ravel() * W0 / w, ys.ravel() * H0 / h], 1)
    kf = []
    for k, z in truth.items():
        zs = cv2.resize(z, (w, h), interpolation=cv2.INTER_NEAREST).ravel().astype(np.float64)
        kf.append((k, uv, np.where(zs > 0, zs, far_slam_m) / S_TRUE))
    return CameraEstimate(R=gt.cam_R.copy(), t=gt.cam_T / S_TRUE, intrinsics=np.array([1.0, 1, 0, 0]),
                          valid=np.ones(len(gt.cam_T), bool), image_size=(W0, H0), keyframes=sorted(truth),
                          keyframe_depths=kf)


def run_scale(gt, frames, corruption=Corruption(), masked=True):
    """Corrupted keyframe depth through the pipeline's depth-scale helper."""
    masks = [(m > 0).astype(np.uint8) for m in gt.masks]
    truth = with_sky(gt)
    backend = CorruptedTruthDepth(truth, {k: masks[k] for k in truth}, corruption)
    est = slam_estimate(gt, truth, slam_image_size(*gt.image_size))
    maps = scale_camera_from_depth(est, enumerate(frames), masks if masked else None, backend, batch_size=2)
    return est, maps, truth


def test_scale_from_corrupted_depth_within_3_percent(scene):
    gt, frames = scene
    assert slam_image_size(*gt.image_size) == slam_image_size(1920, 1080) == (584, 328)
    assert slam_image_size(640, 480) == (512, 384)                     # tram-facts.md 1.4
    for seed in range(4):
        est, maps, truth = run_scale(gt, frames, Corruption(seed=seed))
        assert est.scale_source == "depth:truth+corruption" and est.stats["depth_model"] == "truth+corruption"
        assert len(est.stats["keyframe_scales"]) == len(truth) == 5
        assert abs(est.scale / S_TRUE - 1) <= 0.03, seed
        assert scale_error_percent(est.t, gt.cam_T) <= 3.0, seed
    assert all(d.shape == (328, 584) for d in maps.values())


def test_the_corruption_defeats_a_plain_alignment(scene):
    """Least squares over every pixel is pulled off by the sky, the far range and the people,
    so passing the 3 % above is the robust estimator's doing."""
    gt, frames = scene
    est, maps, truth = run_scale(gt, frames)
    metric = np.concatenate([maps[k].ravel() for k, _, _ in est.keyframe_depths])
    slam = np.concatenate([d for _, _, d in est.keyframe_depths]) * S_TRUE / est.scale   # back to SLAM units
    least_squares = float(metric @ slam / (slam @ slam))
    assert abs(least_squares / S_TRUE - 1) > 0.06                     # twice the tolerance
    sky = np.concatenate([cv2.resize(z, (584, 328), interpolation=cv2.INTER_NEAREST).ravel() <= 0
                          for z in truth.values()])
    assert 0.1 < sky.mean() < 0.15 and (metric[sky] >= 6.0).all()


def test_without_the_person_mask_the_scale_is_worse(scene):
    """People read 30 % closer; the estimator's person exclusion is what removes them."""
    gt, frames = scene
    quiet = Corruption(noise=0.0, frame_scale=0.0)
    masked, _, _ = run_scale(gt, frames, quiet)
    unmasked, _, _ = run_scale(gt, frames, quiet, masked=False)
    assert abs(masked.scale / S_TRUE - 1) < abs(unmasked.scale / S_TRUE - 1)


@pytest.mark.slow
def test_full_walk_along_24_keyframes():
    gt = rendered(Scene("walk-along", "walk-along", 240, 640, 360))
    est, _, truth = run_scale(gt, _frames(gt.video))
    assert len(truth) == 24
    assert scale_error_percent(est.t, gt.cam_T) <= 3.0
