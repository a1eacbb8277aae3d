"""Lite camera backend (masked COLMAP SfM + tracked PnP) on real and synthetic frames."""

import copy

import cv2
import numpy as np
import pytest

from conftest import rendered, shared_data
from tram_engine.bench import Scene, load_sevenscenes
from tram_engine.camera import estimate_camera
from tram_engine.camera.keyframes import select_keyframes
from tram_engine.camera.pipeline import apply_depth_scale
from tram_engine.geometry import umeyama
from tram_engine.metrics.trajectory import Trajectory, absolute_trajectory_error
from tram_engine.video import VideoError, open_frames


def _traj(P):
    return Trajectory(np.arange(len(P), dtype=float), P, np.tile(np.eye(3), (len(P), 1, 1)))


@pytest.fixture(scope="module")
def sevenscenes():
    frames, gt, depth = load_sevenscenes(shared_data("sevenscenes_rgbd_subset", "frames"))
    est = estimate_camera(frames, intrinsics=[585, 585, 320, 240])
    return est, gt, depth


def test_sevenscenes_ate_sim3_under_2cm(sevenscenes):
    est, gt, _ = sevenscenes
    assert est.valid.all() and len(est.t) == 150
    stats = absolute_trajectory_error(_traj(est.t), _traj(gt[:, :3, 3]), "sim3", by_index=True)
    assert stats["rmse"] <= 0.020


def test_sevenscenes_metric_with_sensor_depth(sevenscenes):
    est, gt, depth = sevenscenes
    scaled = copy.deepcopy(est)
    apply_depth_scale(scaled, depth, None, "depth:sensor")
    stats = absolute_trajectory_error(_traj(scaled.t), _traj(gt[:, :3, 3]), "se3", by_index=True)
    assert stats["rmse"] <= 0.04   # ATE-S: metric, no scale correction
    assert scaled.scale_source == "depth:sensor"


def test_sevenscenes_scale_survives_noise_and_outliers(sevenscenes, rng):
    est, gt, depth = sevenscenes
    true_scale = umeyama(est.t, gt[:, :3, 3], with_scale=True).s
    noisy = {}
    for i, d in depth.items():
        n = d * rng.normal(1.0, 0.10, size=d.shape).astype(np.float32)   # 10% multiplicative noise
        out = rng.uniform(size=d.shape) < 0.05                            # 5% outlier pixels
        n[out] = rng.uniform(0.1, 9.0, size=out.sum())
        n[d == 0] = 0
        noisy[i] = n
    scaled = copy.deepcopy(est)
    apply_depth_scale(scaled, noisy, None, "depth:noisy")
    assert abs(scaled.scale / true_scale - 1) <= 0.03


def test_world_is_gravity_aligned_with_floor_below(sevenscenes):
    est, _, _ = sevenscenes
    assert est.gravity_aligned
    assert np.all(est.t[:, 2] > 0)                      # cameras above the floor
    np.testing.assert_allclose(est.t[0, :2], 0, atol=1e-9)
    fwd = est.R[0][:, 2]
    assert fwd[0] == pytest.approx(0, abs=1e-9) and fwd[1] > 0   # first camera looks along +Y


def _textured(rng, h=240, w=320):
    base = rng.uniform(0, 255, size=(h // 8, w // 8)).astype(np.float32)
    img = cv2.resize(base, (w * 2, h * 2), interpolation=cv2.INTER_CUBIC)
    return np.clip(img, 0, 255).astype(np.uint8)


def test_static_camera_is_detected(rng):
    scene = _textured(rng)
    frames = []
    for i in range(20):
        noise = rng.normal(0, 2, size=(240, 320))
        crop = np.clip(scene[:240, :320] + noise, 0, 255).astype(np.uint8)
        frames.append(cv2.cvtColor(crop, cv2.COLOR_GRAY2BGR))
    est = estimate_camera(frames, focal=300.0)
    assert est.static and est.valid.all()
    np.testing.assert_allclose(est.R[5], est.R[0])
    np.testing.assert_allclose(est.t, est.t[0:1].repeat(20, 0))


def test_keyframes_follow_motion(rng):
    scene = _textured(rng)
    grays = [scene[:240, 2 * i:2 * i + 320].copy() for i in range(60)]   # 2 px per frame pan
    sel = select_keyframes(grays)
    gaps = np.diff(sel.keyframes)
    assert not sel.static
    # threshold 0.025 * 320 = 8 px: a keyframe once the image moved more than that (5 frames of 2 px)
    assert np.all(gaps <= 5) and np.all(gaps[:-1] >= 3) and np.median(gaps) == 5


def test_blank_and_fully_masked_frames_are_refused(rng):
    blank = [np.zeros((120, 160, 3), np.uint8) for _ in range(5)]
    with pytest.raises(ValueError, match="blank"):
        estimate_camera(blank, focal=100.0)
    scene = _textured(rng)
    frames = [cv2.cvtColor(scene[:240, i:i + 320], cv2.COLOR_GRAY2BGR) for i in range(0, 50, 10)]
    masks = [np.ones((240, 320), np.uint8) for _ in frames]
    with pytest.raises(ValueError, match="masks cover the whole image"):
        estimate_camera(frames, masks, focal=300.0)
    with pytest.raises(ValueError, match="no frames"):
        estimate_camera([], focal=300.0)


def test_unreadable_video(tmp_path):
    bad = tmp_path / "clip.mp4"
    bad.write_bytes(b"\x00" * 100)
    with pytest.raises(VideoError, match="clip.mp4"):
        open_frames(bad)
    with pytest.raises(VideoError, match="not found"):
        open_frames(tmp_path / "missing.mp4")
    (tmp_path / "empty").mkdir()
    with pytest.raises(VideoError, match="no image frames"):
        open_frames(tmp_path / "empty")


def test_cli_camera_writes_tum(tmp_path, capsys):
    from tram_engine.cli import main

    root = shared_data("sevenscenes_rgbd_subset", "frames")
    out = tmp_path / "traj.txt"
    code = main(["camera", str(root), "--pattern", "*.color.jpg", "--intrinsics", "585,585,320,240", "--fps", "30",
                 "--end", "40", "--depth", str(root), "--progress", "none", "-o", str(out)])
    assert code == 0
    text = capsys.readouterr().out
    assert "focal 585.00 px (user)" in text and "depth:given" in text
    rows = np.loadtxt(out)
    assert rows.shape == (40, 8)
    np.testing.assert_allclose(rows[:, 0], np.arange(40) / 30, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(rows[:, 4:], axis=1), 1, atol=1e-6)
    assert main(["camera", str(root), "-o", str(out), "--intrinsics", "1,2"]) == 2


@pytest.fixture(scope="module")
def tiny_walk():
    from tram_engine.bench import SUITES

    return rendered(SUITES["ci"][0], with_inputs=True)


def test_focal_search_reuses_its_map_of_every_keyframe(tiny_walk):
    from tram_engine.camera import lite

    gt, frames, masks = tiny_walk
    est = lite.estimate(frames, masks)
    assert est.stats["maps"] == 0                      # no mapping after the search's own
    assert abs(est.intrinsics[0] / gt.K[0, 0] - 1) <= 0.05
    # The map measures its focal: the focals it is consistent with (measured: 255-312 px, errors within
    # 5%) hold the true one and span less than the 1.4x that leaves a focal to the lens prior.
    low, high = est.stats["focal_consistent_px"]
    assert low <= gt.K[0, 0] <= high and high / low < 1.4
    assert est.focal_source == "estimated:bundle-adjustment" and not any("barely" in w for w in est.warnings)
    again = lite.estimate(frames, masks)               # one COLMAP thread: the same camera, bit for bit
    assert np.array_equal(again.intrinsics, est.intrinsics) and np.array_equal(again.R, est.R)
    assert np.array_equal(again.t, est.t)


def test_a_runaway_final_focal_gives_way_to_the_searched_one(tiny_walk, monkeypatch):
    """With a subset searched, the map of every keyframe refines the focal once more; when that runs
    far from the search's value (here forced: the map is made at 8x the focal), the search's focal
    is held instead."""
    from tram_engine.camera import keyframe_map, lite

    _, frames, masks = tiny_walk
    real_map, calls = keyframe_map.KeyframeMap.map, []

    def runaway(self, K, refine_focal=False, seed=None, keyframes=None, mapper="global"):
        calls.append((keyframes is None, refine_focal, K[0]))
        if keyframes is None and refine_focal:
            return real_map(self, [8 * K[0], 8 * K[1], K[2], K[3]], False, seed, None, mapper)
        return real_map(self, K, refine_focal, seed, keyframes, mapper)

    monkeypatch.setattr(keyframe_map.KeyframeMap, "map", runaway)
    est = lite.estimate(frames, masks, options=lite.LiteOptions(search_keyframes=4))   # 320 px wide: scale 1
    (all_kf, refined, searched), held = calls[-2], calls[-1]
    assert all_kf and refined and held == (True, False, searched)   # the last map held the searched focal
    assert any(t[1] == searched for t in est.stats["focal_trials"])
    assert est.intrinsics[0] == pytest.approx(searched, rel=1e-9)


def test_a_map_that_never_looks_sound_is_tried_four_times_and_flagged(tiny_walk, monkeypatch):
    from tram_engine.camera import keyframe_map, lite

    gt, frames, masks = tiny_walk
    monkeypatch.setattr(keyframe_map, "MAX_REPROJECTION_PX", 0.0)   # every map now counts as distorted
    est = lite.estimate(frames, masks, intrinsics=gt.intrinsics)
    assert est.stats["maps"] == keyframe_map.MAP_ATTEMPTS
    assert any("may be distorted" in w for w in est.warnings)
    assert est.valid.all()                                           # the best map is still used


def _rotation_errors_deg(est_R, gt_R) -> np.ndarray:
    """Per frame: the angle between true and estimated rotation after the best world rotation."""
    from tram_engine.camera.rotation import nearest_rotation

    A = nearest_rotation(np.einsum("fij,fkj->ik", gt_R, est_R))
    cos = (np.einsum("fij,fij->f", A @ est_R, gt_R) - 1) / 2
    return np.degrees(np.arccos(np.clip(cos, -1, 1)))


@pytest.mark.parametrize("scene", [Scene("tiny-pan", "pan", 48, 320, 180),
                                   pytest.param(Scene("pan", "pan", 120, 640, 360), marks=pytest.mark.slow)],
                         ids=lambda scene: scene.name)
def test_a_pan_is_solved_as_a_rotation_with_its_focal(scene):
    """The pan preset: a camera standing to the side and turning to follow the person (under 25 cm
    of sway). SfM sees no parallax there; the rotation path measures every frame. Measured: 0.35 deg
    mean error on both scenes, 0.52 / 0.55 deg max (the sway is some parallax); focal 3.8% off on the tiny one."""
    from tram_engine.camera import lite

    gt, frames, masks = rendered(scene, with_inputs=True)
    est = estimate_camera(frames, masks, intrinsics=gt.intrinsics)
    assert est.stats["motion_class"] == "rotation" and est.valid.all()
    errors = _rotation_errors_deg(est.R, gt.cam_R)
    assert errors.mean() <= 0.5 and errors.max() <= 1.0
    assert np.ptp(est.t, axis=0).max() == 0.0                      # the centre is held
    searched = lite.estimate(frames, masks)
    assert searched.stats["motion_class"] == "rotation"
    assert searched.focal_source == "estimated:rotation"
    assert abs(searched.intrinsics[0] / gt.K[0, 0] - 1) <= 0.05
