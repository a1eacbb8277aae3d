"""Several people through the world stage: one world, one floor, every track named by its id."""

from pathlib import Path
from types import SimpleNamespace

import numpy as np

from tram_engine.body.lite import BodyTrack
from tram_engine.camera.base import CameraEstimate
from tram_engine.pipeline import ReconstructOptions
from tram_engine.world.scene import compose_world
from tram_engine.skeleton import template_rest_joints
from tram_engine.world.contacts import check_consistency


def _standing(track_id, frames, x, z, rest):
    """A person standing upright in the camera frame (OpenCV axes: y down), x m right, z m ahead."""
    M = len(frames)
    R = np.tile(np.eye(3), (M, 24, 1, 1))
    R[:, 0] = np.diag([1.0, -1.0, -1.0])       # canonical +Y up -> camera -Y (up in the image)
    t = np.tile([x, 0.0, z], (M, 1)) + np.outer(np.asarray(frames) * 0.01, [1.0, 0.0, 0.0])
    return BodyTrack(track_id, np.asarray(frames), R, t, rest, np.ones(M))


def test_every_body_lands_in_one_world_on_one_floor():
    F = 60
    level = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])     # OpenCV camera axes in the Z-up world
    camera = CameraEstimate(R=np.tile(level, (F, 1, 1)), t=np.tile([0, 0, 1.5], (F, 1)),
                            intrinsics=np.array([800, 800, 320, 180.0]), valid=np.ones(F, bool), static=True,
                            gravity_aligned=True)
    rest = template_rest_joints(1.75)
    bodies = [_standing(3, range(0, 60), -0.5, 5.0, rest), _standing(7, range(20, 50), 1.0, 6.0, rest)]
    source = SimpleNamespace(fps=30.0, width=640, height=360, frame_count=F)
    result = compose_world(camera, bodies, source, Path("two.mp4"), (0, F), ReconstructOptions())
    assert [p.name for p in result.people] == ["person_3", "person_7"]
    assert [p.track_id for p in result.people] == [3, 7]
    np.testing.assert_array_equal(result.people[1].frames, np.arange(20, 50))
    for person in result.people:
        assert check_consistency(person) < 1e-4
    # Their distance apart in the world is the distance apart in the camera frame (one world).
    a, b = result.people[0], result.people[1]
    shared = np.flatnonzero(np.isin(a.frames, b.frames))
    gap = np.linalg.norm(a.joints_world[shared, 0] - b.joints_world[:, 0], axis=1)
    np.testing.assert_allclose(gap, np.hypot(1.5, 1.0), atol=0.02)
    # One floor for everyone: both stand on it.
    for person in result.people:
        lowest = person.joints_world[:, [7, 8, 10, 11], 2].min(axis=1)
        assert abs(np.median(lowest)) < 0.05


def test_reconstruct_boxing_keeps_every_person_or_the_most_prominent(tmp_path):
    """A real 87-frame clip with two boxers tracked: all of them by default, one with --max-people 1
    (with a warning), and the second run reuses the people and camera stages."""
    from conftest import shared_data
    from tram_engine.contract import load_result
    from tram_engine.people import load_people
    from tram_engine.pipeline import ReconstructOptions, reconstruct

    video = shared_data("videos_people_more", "slahmr_davis_boxing-fisheye_inputcrop.mp4")
    cache = tmp_path / "cache"
    result = reconstruct(video, tmp_path / "all.npz", ReconstructOptions(cache_dir=str(cache)))
    people = load_people(next(cache.glob("people-*/people.npz")))
    assert len(people.tracks) >= 2
    assert [p.name for p in result.people] == [f"person_{t.track_id}" for t in people.tracks]
    assert load_result(tmp_path / "all.npz").people[1].name == result.people[1].name
    # people[0] is the most prominent; every reconstructed track's frames are its detected frames
    for person, track in zip(result.people, people.tracks):
        np.testing.assert_array_equal(person.frames, track.start + np.flatnonzero(track.detected))
    stages = {p.name for p in cache.iterdir()}
    one = reconstruct(video, tmp_path / "one.npz", ReconstructOptions(cache_dir=str(cache), max_people=1))
    assert [p.name for p in one.people] == [result.people[0].name]
    left = len(people.tracks) - 1
    assert any(f"{left} {'was' if left == 1 else 'were'} left out" in w for w in one.warnings)
    added = {p.name for p in cache.iterdir()} - stages
    assert len(added) == 1 and added.pop().startswith("body")      # people and camera stages reused
