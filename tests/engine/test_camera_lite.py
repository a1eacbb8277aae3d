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


class _FakeMap:
    """Stands in for the keyframe map: each start's mapping converges to `converge(start, keyframes,
    mapper)` = (focal, reprojection error, keyframes registered or None for all), and every call is
    recorded."""

    class _Rec:
        def __init__(self, focal, err, n, centres=()):
            self.cameras = {1: type("Cam", (), {"params": [focal, 160.5, 90.5]})()}
            self.err, self.n = err, n
            self.images = {i: _PosedImage(f, c) for i, (f, c) in enumerate(centres)}

        def num_reg_images(self):
            return self.n

        def compute_mean_reprojection_error(self):
            return self.err

    def __init__(self, converge, keyframes=80):
        self.converge, self.calls = converge, []
        self.keyframes = [f"{i:06d}.jpg" for i in range(keyframes)]

    def map(self, K, refine_focal=False, seed=None, keyframes=None, mapper="global"):
        self.calls.append((K[0], keyframes, mapper))
        focal, err, *more = self.converge(K[0], keyframes, mapper)
        n = more[0] if more and more[0] is not None else (len(keyframes) if keyframes is not None
                                                          else len(self.keyframes))
        return self._Rec(focal, err, n, more[1] if len(more) > 1 else ())


class _PosedImage:
    """A registered image as pycolmap shows it: name, has_pose, cam_from_world()."""

    def __init__(self, frame, centre, rotation=np.eye(3)):
        self.name, self.has_pose = f"{frame:06d}.jpg", True
        R = np.asarray(rotation)
        self._T = type("T", (), {"rotation": type("Rot", (), {"matrix": lambda _: R})(),
                                 "translation": -R @ np.asarray(centre, dtype=float)})()

    def cam_from_world(self):
        return self._T


def _walk(frames, jump_after=None, jump=0.0):
    """Keyframe centres of a camera walking at a varying speed (uneven keyframe spacing), optionally
    displaced by `jump` metres from the keyframe after `jump_after` on."""
    out, x = [], 0.0
    for i, f in enumerate(frames):
        if i:
            x += 0.01 * (1 + 0.3 * np.sin(f / 20)) * (f - frames[i - 1])
        out.append((f, [x + (jump if jump_after is not None and i > jump_after else 0.0), 0.02 * np.sin(f / 9), 0]))
    return out


def test_focal_search_maps_a_matched_subset_and_stops_at_a_good_start():
    from tram_engine.camera import lite

    names = [f"{i:06d}.jpg" for i in range(0, 240, 3)]           # 80 keyframes
    kmap = _FakeMap(lambda start, kf, mapper: (500.0, 0.3))
    focal, trials, full = lite.search_focal(kmap, (320, 180), names)
    [(first, subset, _)] = kmap.calls                              # one start was enough
    assert first == pytest.approx(lite.FOCAL_STARTS[0] * 320)
    assert len(subset) <= lite.SEARCH_KEYFRAMES and subset == names[::4]   # a power-of-two stride
    assert focal == 500.0 and len(trials) == 1 and full is None     # the caller maps all keyframes


def test_focal_search_passes_over_an_implausible_focal():
    from tram_engine.camera import lite

    names = [f"{i:06d}.jpg" for i in range(20)]
    runaway = lite.FOCAL_STARTS[0] * 320
    kmap = _FakeMap(lambda start, kf, mapper: (25 * 320.0, 0.2) if start == runaway else (300.0, 0.3))
    focal, trials, _ = lite.search_focal(kmap, (320, 180), names)
    assert focal == 300.0 and trials[0][1] == 25 * 320.0           # a lower error, but no lens is that long


def test_focal_search_goes_on_past_a_stalled_start():
    from tram_engine.camera import lite

    names = [f"{i:06d}.jpg" for i in range(40)]
    stalled = lite.FOCAL_STARTS[0] * 320
    kmap = _FakeMap(lambda start, kf, mapper: (0.7 * start, 1.1) if start == stalled else (400.0, 0.35))
    focal, trials, _ = lite.search_focal(kmap, (320, 180), names)
    assert [t[0] for t in trials[:2]] == pytest.approx([stalled, lite.FOCAL_STARTS[1] * 320])
    assert focal == 400.0
    _, every, full = lite.search_focal(_FakeMap(lambda s, kf, mapper: (400.0, 0.35)), (320, 180), names,
                                       all_starts=True, max_keyframes=None)
    assert full is not None and full.n == 80                        # every keyframe: that map is the result
    assert len(every) == len(lite.FOCAL_STARTS)                     # the benchmark's baseline: no early stop


def test_path_jump_flags_a_split_map_not_a_changing_speed():
    from tram_engine.camera import lite

    frames = [0, 4, 9, 12, 20, 27, 31, 40, 44, 52, 60, 63, 70]
    steady = _FakeMap._Rec(400.0, 0.3, 13, _walk(frames))
    assert 0.5 < lite.path_jump(steady) < 1.6
    # a person standing still then walking off: slow steps next to fast ones are no jump
    start_stop = _FakeMap._Rec(400.0, 0.3, 13, [(f, [0.0 if f < 30 else 0.01 * (f - 30), 0, 0]) for f in frames])
    assert lite.path_jump(start_stop) <= lite.PATH_JUMP_RATIO
    split = _FakeMap._Rec(400.0, 0.3, 13, _walk(frames, 6, 0.5))      # 0.5 m more on a 0.09 m step
    assert lite.path_jump(split) > lite.PATH_JUMP_RATIO
    assert lite.path_jump(_FakeMap._Rec(400.0, 0.3, 3, _walk(frames[:3]))) == 0.0


def test_keyframes_map_globally_and_fall_back_to_incremental_when_that_looks_wrong():
    from tram_engine.camera import lite

    K = [400, 400, 160, 90]
    good = _FakeMap(lambda s, kf, mapper: (400.0, 0.65))                       # real video's error level
    rec, used, maps, reference = lite.map_keyframes(good, K)
    assert used == "global" and [c[2] for c in good.calls] == ["global"] and maps == 1   # a sound map is final
    assert reference == 0.65
    # a global map with an error no sound map has: the incremental one is kept when it is sound
    bad_global = _FakeMap(lambda s, kf, mapper: (400.0, 2.0 if mapper == "global" else 0.3))
    rec, used, maps, _ = lite.map_keyframes(bad_global, K)
    assert used == "incremental" and rec.err == 0.3 and maps == 2
    # both wrong: the mappers take turns up to the limit, and the better map is kept
    both_bad = _FakeMap(lambda s, kf, mapper: (400.0, 1.6 if mapper == "global" else 1.8))
    _, used, maps, _ = lite.map_keyframes(both_bad, K)
    assert used == "global" and maps == lite.MAP_ATTEMPTS
    assert [c[2] for c in both_bad.calls] == ["global", "incremental"] * (lite.MAP_ATTEMPTS // 2)
    # too few keyframes in the global map outweighs a complete incremental one
    partial = _FakeMap(lambda s, kf, mapper: (400.0, 0.3, 50) if mapper == "global" else (400.0, 0.8))
    assert lite.map_keyframes(partial, K)[1] == "incremental"
    # a global map that jumps along the path: a sound incremental map replaces it, but one that
    # reprojects far worse than the global map of the same keyframes is bent, and tried again
    frames = [0, 4, 9, 12, 20, 27, 31, 40, 44, 52, 60, 63, 70]

    def jumping(incremental_error):
        return _FakeMap(lambda s, kf, mapper: (400.0, 0.4, 13, _walk(frames, 6, 0.5)) if mapper == "global"
                        else (400.0, incremental_error, 13, _walk(frames)), keyframes=13)

    assert lite.map_keyframes(jumping(0.45), K)[1:3] == ("incremental", 2)
    assert lite.map_keyframes(jumping(0.9), K)[2] == lite.MAP_ATTEMPTS
    # the incremental mapper alone, when asked for
    only = _FakeMap(lambda s, kf, mapper: (400.0, 1.0))
    assert lite.map_keyframes(only, K, mapper="incremental")[1:] == ("incremental", 1, None)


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
    again = lite.estimate(frames, masks)               # one COLMAP thread: the same camera, bit for bit
    assert np.array_equal(again.intrinsics, est.intrinsics) and np.array_equal(again.R, est.R)
    assert np.array_equal(again.t, est.t)


def test_a_short_clip_gets_enough_keyframes_for_the_focal_search():
    from tram_engine.camera import lite

    assert lite.densify_keyframes([0, 12, 18, 22, 34, 46, 47], 16) == [
        0, 3, 6, 9, 12, 15, 18, 22, 25, 28, 31, 34, 37, 40, 46, 47]
    assert lite.densify_keyframes([0, 1, 2], 16) == [0, 1, 2]           # no frame in between to add
    assert lite.densify_keyframes(list(range(0, 200, 10)), 16) == list(range(0, 200, 10))


def test_a_runaway_final_focal_gives_way_to_the_searched_one(tiny_walk, monkeypatch):
    """With a subset searched, the map of every keyframe refines the focal once more; when that runs
    far from the search's value (here forced: the map is made at 8x the focal), the search's focal
    is held instead."""
    from tram_engine.camera import lite

    _, frames, masks = tiny_walk
    real_map, calls = lite._KeyframeMap.map, []

    def runaway(self, K, refine_focal=False, seed=None, keyframes=None, mapper="global"):
        calls.append((keyframes is None, refine_focal, K[0]))
        if keyframes is None and refine_focal:
            return real_map(self, [8 * K[0], 8 * K[1], K[2], K[3]], False, seed, None, mapper)
        return real_map(self, K, refine_focal, seed, keyframes, mapper)

    monkeypatch.setattr(lite._KeyframeMap, "map", runaway)
    est = lite.estimate(frames, masks, options=lite.LiteOptions(search_keyframes=4))   # 320 px wide: scale 1
    (all_kf, refined, searched), held = calls[-2], calls[-1]
    assert all_kf and refined and held == (True, False, searched)   # the last map held the searched focal
    assert any(t[1] == searched for t in est.stats["focal_trials"])
    assert est.intrinsics[0] == pytest.approx(searched, rel=1e-9)


def test_a_map_that_never_looks_sound_is_tried_four_times_and_flagged(tiny_walk, monkeypatch):
    from tram_engine.camera import lite

    gt, frames, masks = tiny_walk
    monkeypatch.setattr(lite, "MAX_REPROJECTION_PX", 0.0)           # every map now counts as distorted
    est = lite.estimate(frames, masks, intrinsics=gt.intrinsics)
    assert est.stats["maps"] == lite.MAP_ATTEMPTS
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
