"""How well a map measures its focal length (tram_engine.camera.focal_profile), on maps built in
pycolmap from known cameras and points: a camera that walks and turns through a deep room measures
its focal; one that only slides (a critical motion for self-calibration) does not."""

import numpy as np
import pytest

pycolmap = pytest.importorskip("pycolmap")

from tram_engine.camera.focal_profile import TOLERANCE, held_map, plausible_factor, profile_focal  # noqa: E402
from tram_engine.camera.keyframe_map import pinhole_params  # noqa: E402

W, H = 640, 480


def _map(turning: bool, focal: float = 600.0, frames: int = 12, points: int = 300, noise_px: float = 0.5):
    """A bundle-adjusted-looking map: every point seen in every frame, with `noise_px` of pixel noise."""
    rng = np.random.default_rng(0)
    options = pycolmap.SyntheticDatasetOptions()
    options.num_rigs, options.num_cameras_per_rig, options.num_frames_per_rig = 1, 1, frames
    options.num_points3D, options.num_points2D_without_point3D = points, 0
    options.camera_model_id = pycolmap.CameraModelId.SIMPLE_PINHOLE
    options.camera_params = [focal, W / 2, H / 2]
    options.camera_width, options.camera_height = W, H
    options.sensor_from_rig_translation_stddev = options.sensor_from_rig_rotation_stddev = 0.0
    rec = pycolmap.synthesize_dataset(options)
    if turning:     # forward and sideways through a room 4-12 m deep, turning 30 degrees
        xyz = np.column_stack([rng.uniform(-3, 3, points), rng.uniform(-2, 2, points), rng.uniform(4, 12, points)])
        centres = np.column_stack([np.linspace(-1.5, 1.5, frames), np.zeros(frames), np.linspace(0, 1, frames)])
        yaw = np.radians(np.linspace(15, -15, frames))
    else:           # sliding past a wall 10 m away, never turning
        xyz = np.column_stack([rng.uniform(-3, 3, points), rng.uniform(-2, 2, points), rng.uniform(9.7, 10.3, points)])
        centres = np.column_stack([np.linspace(-1, 1, frames), np.zeros(frames), np.zeros(frames)])
        yaw = np.zeros(frames)
    for pid, p in zip(sorted(rec.points3D), xyz):
        rec.points3D[pid].xyz = p
    for fid, c, a in zip(sorted(rec.frames), centres, yaw):
        R = np.array([[np.cos(a), 0, -np.sin(a)], [0, 1, 0], [np.sin(a), 0, np.cos(a)]])
        rec.frames[fid].rig_from_world = pycolmap.Rigid3d(pycolmap.Rotation3d(R), -R @ c)
    K = np.array([[focal, 0, W / 2], [0, focal, H / 2], [0, 0, 1]])
    for image in rec.images.values():
        Rt = image.cam_from_world().matrix()
        for point in image.points2D:
            x = K @ (Rt[:, :3] @ rec.points3D[point.point3D_id].xyz + Rt[:, 3])
            point.xy = x[:2] / x[2] + rng.normal(0, noise_px, 2)
    return rec


def test_a_turning_camera_measures_its_focal():
    profile = profile_focal(pycolmap, _map(turning=True))
    low, high, low_open, high_open = profile.consistent()
    assert 0.9 <= low <= 1.0 <= high <= 1.1 and not (low_open or high_open)
    assert not profile.loose()
    # Held 10% off, the map reprojects clearly worse (measured: +12% and +8%).
    assert min(profile.errors[0.9], profile.errors[1.1]) > (1 + TOLERANCE) * profile.errors[1.0]
    assert plausible_factor(profile, W, (35.0, 40.0)) is None   # a measured focal stays, plausible or not


def test_a_sliding_camera_leaves_the_focal_open_and_a_plausible_lens_is_held():
    rec = _map(turning=False, focal=200.0)          # 116 degrees across: wider than the checks allow
    profile = profile_focal(pycolmap, rec)
    low, high, low_open, high_open = profile.consistent()
    assert (low, high, low_open, high_open) == (0.6, 1.6, True, True) and profile.loose()
    factor = plausible_factor(profile, W, (35.0, 100.0))
    assert 0.5 * W / np.tan(np.radians(50)) == pytest.approx(factor * 200.0)
    held, error = held_map(pycolmap, rec, factor * 200.0)
    assert pinhole_params(next(iter(held.cameras.values())))[0] == pytest.approx(factor * 200.0)
    assert error <= (1 + TOLERANCE) * min(profile.errors.values())
    assert pinhole_params(next(iter(rec.cameras.values())))[0] == 200.0    # the map given is left as it was


def test_the_camera_stage_keeps_a_plausible_lens_where_the_map_leaves_it_open():
    from tram_engine.camera.lite import _judge_focal

    rec = _map(turning=False, focal=200.0)
    kept, source, stats, warnings = _judge_focal(pycolmap, rec, (H, W), 1.0, 1, "estimated:bundle-adjustment")
    focal = pinhole_params(next(iter(kept.cameras.values())))[0]
    assert np.degrees(2 * np.arctan(0.5 * W / focal)) == pytest.approx(99.9, abs=0.01)
    assert source == "estimated:bundle-adjustment+lens-prior"
    assert stats["focal_consistent_open"] == [True, True]
    (warning,) = warnings
    assert warning.startswith("the camera's motion barely measures the focal length: held anywhere from at most "
                              "120 to at least 320 px") and "is used instead of 200 px (116 degrees)" in warning
    rec = _map(turning=True)
    kept, source, stats, warnings = _judge_focal(pycolmap, rec, (H, W), 1.0, 1, "estimated:bundle-adjustment")
    assert kept is rec and source == "estimated:bundle-adjustment" and warnings == []
