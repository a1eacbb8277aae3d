"""The PoseLandmarker bundle made from the mediapipe wheel, and the multi-person detector's parts."""

import zipfile

import numpy as np
import pytest

from conftest import shared_data
from tram_engine.people.detect import Detection, merge_duplicates, square_tiles

LAYOUT = np.random.default_rng(3).uniform(0, 1, (33, 2))


def _pose(x, y, h, vis=0.9):
    lm = np.column_stack([x + 0.4 * h * LAYOUT[:, 0], y + h * LAYOUT[:, 1], np.full(33, vis)])
    return Detection(lm, np.zeros((33, 3)), None, "full")


def test_bundle_is_built_from_the_wheel_and_loads(tmp_path):
    pytest.importorskip("mediapipe")
    from mediapipe.tasks.python import BaseOptions, vision

    from tram_engine.people.bundle import pose_bundle

    bundle = pose_bundle(tmp_path)
    assert bundle.parent == tmp_path and bundle.suffix == ".task"
    with zipfile.ZipFile(bundle) as z:
        assert sorted(z.namelist()) == ["pose_detector.tflite", "pose_landmarks_detector.tflite"]
    stamp = bundle.stat().st_mtime_ns
    assert pose_bundle(tmp_path) == bundle and bundle.stat().st_mtime_ns == stamp   # built once
    options = vision.PoseLandmarkerOptions(base_options=BaseOptions(model_asset_path=str(bundle)),
                                           running_mode=vision.RunningMode.IMAGE, num_poses=2)
    with vision.PoseLandmarker.create_from_options(options):
        pass
    assert not list(tmp_path.glob("*.tmp"))


def test_detector_finds_the_tennis_player(tmp_path, monkeypatch):
    pytest.importorskip("mediapipe")
    from tram_engine.people.detect import MultiPoseDetector
    from tram_engine.video import open_frames

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    video = open_frames(shared_data("videos_people", "gvhmr_tennis.mp4"))
    detector = MultiPoseDetector((video.width, video.height), video.fps, max_poses=4)
    try:
        for _, image in video.frames(0, 3):
            dets = detector.detect(detector.work_image(image))
    finally:
        detector.close()
    assert len(dets) == 1
    box = dets[0].box
    assert 350 < box[3] - box[1] < 600 and dets[0].mask.shape == (720, 812)
    assert dets[0].mask[int(box[1]):int(box[3]), int(box[0]):int(box[2])].mean() > 0.2
    assert (tmp_path / "tram").is_dir()          # the bundle went to the cache folder


def test_the_roi_landmark_graph_poses_the_tennis_player_as_the_full_pass_does(tmp_path, monkeypatch):
    """The wheel's landmark model alone, on the ROI the player's own keypoints give, against the Tasks
    API's pass (detector, then the same model): the same landmarks to a few pixels, the same mask, and
    no pose in an empty crop."""
    pytest.importorskip("mediapipe")
    from tram_engine.people.detect import COCO_IN_BLAZEPOSE, MultiPoseDetector
    from tram_engine.people.finders import PersonBox, RoiPose, roi_from_keypoints
    from tram_engine.people.landmark_graph import BlazePoseLandmarkGraph
    from tram_engine.video import open_frames

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    video = open_frames(shared_data("videos_people", "gvhmr_tennis.mp4"))
    detector = MultiPoseDetector((video.width, video.height), video.fps, max_poses=1, scan_every=0)
    graph = BlazePoseLandmarkGraph()
    try:
        _, image = next(iter(video.frames(0, 1)))
        rgb = detector.work_image(image)
        (full,) = detector.detect(rgb)
        coco = full.landmarks[list(COCO_IN_BLAZEPOSE)]
        landmarks, world, mask, score = RoiPose(graph)(rgb, roi_from_keypoints(PersonBox(full.box, 1.0, coco)))
        assert graph(np.zeros((256, 256, 3), np.uint8)).score < 0.5
    finally:
        detector.close()
        graph.close()
    height = full.box[3] - full.box[1]
    seen = (full.landmarks[:, 2] > 0.5) & (landmarks[:, 2] > 0.5)
    assert seen.sum() >= 25 and score > 0.9
    assert np.median(np.linalg.norm(landmarks[seen, :2] - full.landmarks[seen, :2], axis=1)) < 0.03 * height
    assert np.median(np.linalg.norm(world - full.world, axis=1)) < 0.05              # metres
    ours, theirs = mask > 0.5, full.mask > 0.5
    assert (ours & theirs).sum() / (ours | theirs).sum() > 0.9


def test_a_mediapipe_that_cannot_build_the_landmark_graph_says_which_version_is_needed(monkeypatch):
    pytest.importorskip("mediapipe")
    import tram_engine.people.landmark_graph as landmark_graph

    monkeypatch.setattr(landmark_graph, "_graph_config", lambda path: 'node { calculator: "NotInThisWheel" }')
    with pytest.raises(RuntimeError, match=r"NotInThisWheel.*needs mediapipe 0\.10\.21"):
        landmark_graph.BlazePoseLandmarkGraph()


def test_duplicate_poses_of_one_body_are_merged_best_first():
    a = _pose(100, 100, 200, vis=0.9)
    a_again = Detection(a.landmarks + [3.0, -2.0, -0.2], a.world, None, "seeded")   # same body, a few px off
    b = _pose(160, 100, 200, vis=0.8)       # next to it, overlapping boxes: another person
    kept = merge_duplicates([a_again, b, a])
    assert kept == [a, b]


def test_tiles_cover_a_wide_frame_with_overlap():
    tiles = square_tiles(640, 360)
    assert [t[2] for t in tiles] == [360] * len(tiles) and tiles[0][0] == 0 and tiles[-1][0] + 360 == 640
    assert all(b[0] - a[0] <= 0.6 * 360 + 1 for a, b in zip(tiles, tiles[1:]))
    assert square_tiles(812, 720) == []       # nearly square: the full frame is enough
    assert square_tiles(360, 640)[-1][:2] == (0, 280)


def test_importing_mediapipe_leaves_no_blocked_module_behind():
    """The import blocks jax and friends for mediapipe alone: a None left in sys.modules made scipy's
    ndimage (VIMO's crop, after the people stage in the same process) fail looking for jax arrays."""
    import sys

    from tram_engine.body.vimo.crops import crop
    from tram_engine.people.bundle import import_mediapipe

    import_mediapipe()
    assert all(sys.modules.get(name, 0) is not None for name in ("jax", "sounddevice", "sentencepiece"))
    image = np.full((60, 80, 3), 128, np.uint8)
    assert crop(image, (40, 30), 0.2, size=16).shape == (3, 16, 16)


def _standing_figure(cx, top, h, vis=0.9):
    """BlazePose's 33 landmarks of a person standing upright, facing the camera."""
    rows = {0: 0.05, 11: 0.2, 12: 0.2, 13: 0.35, 14: 0.35, 15: 0.5, 16: 0.5, 23: 0.5, 24: 0.5,
            25: 0.75, 26: 0.75, 27: 0.95, 28: 0.95, 29: 1.0, 30: 1.0, 31: 1.0, 32: 1.0}
    lm = np.zeros((33, 3))
    for i in range(33):
        side = 0 if i == 0 else (-1 if i % 2 else 1)
        lm[i] = (cx + side * 0.1 * h, top + rows.get(i, 0.05 if i < 11 else 0.5) * h, vis)
    return lm


def test_a_pixel_two_masks_claim_goes_to_the_nearer_skeleton():
    from tram_engine.people.lite import paint_labels

    size = (200, 120)
    # A's mask spills over B standing beside her, and more surely than B's own mask.
    mask_a = np.zeros((120, 200), np.float32)
    mask_a[8:115, 40:140] = 0.9
    mask_b = np.zeros((120, 200), np.float32)
    mask_b[8:115, 100:140] = 0.6
    a = Detection(_standing_figure(60, 10, 100), np.zeros((33, 3)), mask_a, "full")
    b = Detection(_standing_figure(120, 10, 100), np.zeros((33, 3)), mask_b, "full")
    labels = paint_labels([a, b], size, 1.0)
    assert (labels[8:115, 40:100] == 1).all()          # A's own, uncontested
    assert (labels[8:115, 100:140] == 2).all()         # contested: B's skeleton is the nearer
    assert (labels[:, 140:] == 0).all() and (labels[:, :40] == 0).all()
    # Masks at another size: the landmarks are scaled with them.
    half = paint_labels([a, b], (100, 60), 0.5)
    assert (half[10:55, 52:70] == 2).all() and (half[10:55, 22:48] == 1).all()


def test_torso_colours_come_from_the_poses_own_pixels():
    """Half behind someone, the torso's polygon holds the other's shirt: only the pixels the frame's
    labels give this pose count, so its colours stay its own."""
    from tram_engine.people.lite import torso_histogram
    from tram_engine.people.track import bhattacharyya

    rgb = np.zeros((120, 200, 3), np.uint8)
    rgb[:, :] = (30, 60, 200)            # her blue shirt
    rgb[:, 100:] = (200, 40, 30)         # the red shirt of the one in front, over her right half
    lm = _standing_figure(60, 10, 100)
    lm[[11, 23], 0], lm[[12, 24], 0] = 70, 130        # her torso spans both shirts
    box = np.array([60.0, 10.0, 140.0, 110.0])
    own = np.zeros((120, 200), bool)
    own[:, :100] = True
    blue = np.zeros_like(rgb)
    blue[:, :] = (30, 60, 200)
    alone = torso_histogram(blue, lm, box)
    assert bhattacharyya(torso_histogram(rgb, lm, box, own), alone) < 0.05
    assert bhattacharyya(torso_histogram(rgb, lm, box), alone) > 0.5
    # A torso whose pixels are all someone else's has no colours of its own.
    assert torso_histogram(rgb, lm, box, np.zeros_like(own)) is None
