"""The floor from the people's feet is taken when the planted feet lie on it, and refused when it
would pass through the camera."""

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from tram_engine.body.lite import BodyTrack
from tram_engine.camera.base import CameraEstimate
from tram_engine.pipeline import ReconstructOptions
from tram_engine.world.scene import compose_world
from tram_engine.skeleton import template_rest_joints
from tram_engine.world.floor import CAMERA_HEIGHT_M

LEVEL = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])     # OpenCV camera axes in the Z-up world


def _walker(track_id, frames, x, below: float, rise: float, rest):
    """Upright in the camera frame, stepping away from 4 to 7 m (half a metre every 10 frames, so
    its feet are planted between steps), its soles on the plane y = below + rise * z (OpenCV axes,
    y down): with below 0 the plane holds the camera."""
    frames = np.asarray(frames)
    M = len(frames)
    R = np.tile(np.eye(3), (M, 24, 1, 1))
    R[:, 0] = np.diag([1.0, -1.0, -1.0])
    z = 4.0 + 0.5 * (np.arange(M) // 10)
    sole = min(rest[j, 1] - h for j, h in {7: 0.07, 8: 0.07, 10: 0.02, 11: 0.02}.items())
    t = np.stack([np.full(M, x), below + rise * z + sole, z], 1)
    return BodyTrack(track_id, frames, R, t, rest, np.ones(M))


def _compose(below, rise):
    F = 60
    camera = CameraEstimate(R=np.tile(LEVEL, (F, 1, 1)), t=np.zeros((F, 3)), valid=np.ones(F, bool), static=True,
                            intrinsics=np.array([200, 200, 320, 180.0]))   # wide: the feet are in view
    rest = template_rest_joints(1.75)
    bodies = [_walker(1, range(F), -1.0, below, rise, rest), _walker(2, range(F), 1.0, below, rise, rest)]
    source = SimpleNamespace(fps=30.0, width=640, height=360, frame_count=F)
    return compose_world(camera, bodies, source, Path("hall.mp4"), (0, F), ReconstructOptions())


def test_a_floor_through_the_camera_is_refused():
    result = _compose(below=0.0, rise=0.15)     # a tilted plane through the camera
    fits = {f["name"]: f for f in result.extra["gravity"]["candidates"]}
    assert fits["feet"]["on_floor"] == 1.0 and fits["feet"]["camera_height_m"] < CAMERA_HEIGHT_M[0]
    assert result.extra["gravity"]["used"] != "feet"
    np.testing.assert_allclose(result.camera.R, np.tile(LEVEL, (60, 1, 1)), atol=1e-12)


def test_a_floor_below_the_camera_is_taken():
    result = _compose(below=1.5, rise=0.15)     # the same tilt, 1.5 m below the camera
    assert "gravity and floor taken from the people's feet (no floor in the scene)" in result.warnings
    assert np.median(result.camera.t[:, 2]) == pytest.approx(1.5 / np.hypot(1, 0.15), abs=0.03)
    assert result.extra["gravity"]["used"] == "feet"


def test_a_scale_cue_that_implies_impossible_motion_is_rejected():
    """SfM's floor 1 cm below a camera that moves a unit per frame: the floor cue's scale would fly
    the camera at thousands of m/s."""
    from tram_engine.world.scene import _people_scale

    F = 40
    rest = template_rest_joints(1.75)
    body = _walker(1, range(F), 0.0, 1.5, 0.0, rest)
    cam_R = np.tile(LEVEL, (F, 1, 1))
    cam_C = np.stack([np.arange(F, dtype=float), np.zeros(F), np.full(F, 0.01)], 1)
    scale, diag, warnings = _people_scale(cam_R, cam_C, [body], 0, 30.0, floor_known=True, height=None)
    assert diag["rejected_cues"] == ["floor"] and diag["cues"]["floor"] > 100
    assert any(w.startswith("the floor scale") and "is rejected" in w for w in warnings)
    assert any("assumes an adult's height" in w for w in warnings)
    assert scale is not None and ("planted_feet" in diag["cues"] or "every scale cue" in " ".join(warnings))
    _, _, given = _people_scale(cam_R, cam_C, [body], 0, 30.0, floor_known=True, height=1.75)
    assert not any("adult's height" in w for w in given)


def test_a_scale_cue_that_implies_implausible_motion_gives_way_to_one_that_does_not(monkeypatch):
    """Both cues possible, but the floor's would carry a handheld camera at 6 m/s (the checks allow 4)
    and the planted feet's at 3: the planted feet's scale is used, and the warning says why."""
    import tram_engine.world.scene as scene

    F = 40
    body = _walker(1, range(F), 0.0, 1.5, 0.0, template_rest_joints(1.75))
    cam_R = np.tile(LEVEL, (F, 1, 1))
    cam_C = np.stack([np.arange(F) / 30.0, np.zeros(F), np.zeros(F)], 1)     # 1 unit/s
    monkeypatch.setattr(scene, "scale_from_people",
                        lambda views, floor_known: (None, {"floor_scale": 6.0, "sliding_scale": 3.0}))
    scale, diag, warnings = scene._people_scale(cam_R, cam_C, [body], 0, 30.0, floor_known=True, height=None)
    assert scale == 3.0 and diag["used_cue"] == "planted_feet" and diag["rejected_cues"] == []
    assert any(w.startswith("the floor scale (6) would move") and "planted feet scale (3) is used" in w
               for w in warnings)
    monkeypatch.setattr(scene, "scale_from_people",
                        lambda views, floor_known: (None, {"floor_scale": 3.5, "sliding_scale": 2.0}))
    scale, diag, _ = scene._people_scale(cam_R, cam_C, [body], 0, 30.0, floor_known=True, height=None)
    assert scale == 3.5 and diag["used_cue"] == "floor"      # both plausible: the floor stays first
