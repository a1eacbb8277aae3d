"""Which way is up: the cue under which every planted foot lies on one floor wins (world/floor.py)."""

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from tram_engine.body.lite import BodyTrack
from tram_engine.camera.base import CameraEstimate
from tram_engine.pipeline import ReconstructOptions
from tram_engine.world.scene import compose_world
from tram_engine.skeleton import ABOVE_SOLE, forward_kinematics, template_rest_joints
from tram_engine.metrics.plausibility import stature
from tram_engine.world.contacts import check_consistency
from tram_engine.world.floor import feet_in_view, floor_of_planted_feet
from tram_engine.world.upright import MIN_UPRIGHT_FRAMES, angle_deg, people_up, upright_axes

LEVEL = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])     # OpenCV camera axes in the Z-up world
UPRIGHT = LEVEL @ np.diag([1.0, -1.0, -1.0])                 # SMPL's y-up body standing in that world
REST = template_rest_joints(1.75)


def _rot_x(deg):
    a = np.radians(deg)
    return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])


def _standing(track_id, frames, xy, cam_R, cam_C, bend_deg=0.0, rest=REST, floor_z=0.0):
    """A person standing still at world xy on the floor z = floor_z, seen by cameras (camera-to-world
    cam_R, centres cam_C); bend_deg tilts the torso forward at the spine."""
    frames = np.asarray(frames)
    M = len(frames)
    local = np.tile(np.eye(3), (M, 24, 1, 1))
    local[:, 0] = UPRIGHT
    local[:, 3] = _rot_x(bend_deg)
    joints, _ = forward_kinematics(rest, local, np.zeros((M, 3)))
    sole = min(joints[0, j, 2] - h for j, h in ABOVE_SOLE.items())
    transl_world = np.tile([xy[0], xy[1], floor_z - sole], (M, 1))
    R_cam = np.einsum("mji,mjk->mik", cam_R[frames], local[:, 0])
    rotmats = local.copy()
    rotmats[:, 0] = R_cam
    J0 = rest[0]
    transl_cam = np.einsum("mji,mj->mi", cam_R[frames], transl_world + J0 - cam_C[frames]) - J0
    return BodyTrack(track_id, frames, rotmats, transl_cam, rest, np.ones(M))


def _compose(camera, bodies, frames):
    source = SimpleNamespace(fps=30.0, width=640, height=360, frame_count=frames)
    return compose_world(camera, bodies, source, Path("street.mp4"), (0, frames), ReconstructOptions())


def _body_axes_tilt(result):
    return max(angle_deg(np.median(upright_axes(p.joints_world), axis=0), [0, 0, 1]) for p in result.people)


def test_upright_axes_keep_straight_frames_only():
    cam_R, cam_C = np.tile(LEVEL, (20, 1, 1)), np.zeros((20, 3))
    straight = _standing(0, range(20), (0, 5), cam_R, cam_C).joints_cam()
    bent = _standing(0, range(20), (0, 5), cam_R, cam_C, bend_deg=40).joints_cam()
    axes = upright_axes(straight)
    assert len(axes) == 20 and angle_deg(axes.mean(0), [0, -1, 0]) < 0.5     # image up in the camera
    assert len(upright_axes(bent)) == 0
    up, count = people_up([straight, bent])
    assert count == 20 and angle_deg(up, [0, -1, 0]) < 0.5
    assert people_up([straight[: MIN_UPRIGHT_FRAMES - 1]]) is None


def test_upright_people_overrule_a_tilted_scene_floor():
    """A walking camera whose scene plane was a slope 25 deg off, with three people standing on the
    floor: under the slope their feet are at three heights, under the camera's own up (it looks
    10 deg down) too, and a plane through their feet and the upright people put them on one floor.
    The slope's camera height gives no scale, so the scale comes from the planted feet."""
    F = 60
    true_R = np.tile(LEVEL @ _rot_x(-10), (F, 1, 1))
    true_C = np.stack([np.zeros(F), np.linspace(0, 2.0, F), np.full(F, 1.5)], 1)
    spots = [(-0.8, 6), (0.8, 8), (0.0, 11)]
    bodies = [_standing(k, range(F), xy, true_R, true_C) for k, xy in enumerate(spots)]
    bad = _rot_x(25)
    camera = CameraEstimate(R=np.einsum("ij,fjk->fik", bad, true_R), t=true_C @ bad.T, valid=np.ones(F, bool),
                            static=False, intrinsics=np.array([800, 800, 320, 180.0]))
    camera.gravity_aligned = True
    result = _compose(camera, bodies, F)
    fits = {f["name"]: f for f in result.extra["gravity"]["candidates"]}
    assert result.extra["gravity"]["used"] in ("feet", "upright people")
    assert fits["upright people"]["on_floor"] == 1.0 and fits["scene floor"]["on_floor"] < 0.5
    assert fits["level"]["on_floor"] < 0.5
    assert any(w.startswith("the scene's floor plane leaves the people's planted feet off one floor")
               for w in result.warnings)
    assert _body_axes_tilt(result) < 1.0
    assert np.degrees(np.arcsin(np.median(result.camera.R[:, 2, 2]))) == pytest.approx(-10, abs=1.0)
    assert result.extra["scale"]["used_cue"] == "planted_feet"
    assert np.median(result.camera.t[:, 2]) == pytest.approx(1.5, abs=0.1)


def test_a_static_camera_gets_its_pitch_from_the_floor_people_stand_on():
    """Three people standing still at three depths: the camera looks 20 deg down, which puts their
    feet at three heights if it is taken as level, and on one plane through their feet."""
    F = 40
    true_R = np.tile(LEVEL @ _rot_x(-20), (F, 1, 1))
    C = np.tile([0.0, 0.0, 2.0], (F, 1))
    bodies = [_standing(k, range(F), xy, true_R, C) for k, xy in enumerate([(-1.5, 4), (1.5, 6), (0, 9)])]
    camera = CameraEstimate(R=np.tile(LEVEL, (F, 1, 1)), t=np.zeros((F, 3)), valid=np.ones(F, bool), static=True,
                            intrinsics=np.array([800, 800, 320, 180.0]))
    result = _compose(camera, bodies, F)
    fits = {f["name"]: f for f in result.extra["gravity"]["candidates"]}
    assert fits["level"]["on_floor"] < 0.5 and result.extra["gravity"]["used"] in ("feet", "upright people")
    assert not any("assumed level" in w for w in result.warnings)
    assert np.degrees(np.arcsin(result.camera.R[0, 2, 2])) == pytest.approx(-20, abs=1.0)
    assert result.camera.t[0, 2] == pytest.approx(2.0, abs=0.05)
    assert _body_axes_tilt(result) < 1.0


def test_feet_out_of_the_picture_do_not_vote_for_the_floor():
    """Two people standing on z = 0 before a level camera 1.5 m up; the near one's feet are below
    the frame's edge and the pose model put them 0.6 m too low. Only the seen feet place the floor."""
    F = 30
    cam_R, C = np.tile(LEVEL, (F, 1, 1)), np.tile([0.0, 0.0, 1.5], (F, 1))
    far = _standing(0, range(F), (0.5, 8), cam_R, C)
    near = _standing(1, range(F), (-0.3, 2), cam_R, C)
    K, W, H = np.array([500, 500, 320, 180.0]), 640, 360
    seen = [feet_in_view(b.joints_cam(), K, W, H) for b in (far, near)]
    assert seen[0].all() and not seen[1].any()          # 1.5 m down at 2 m: 375 px under the centre
    people = []
    for b, drop in ((far, 0.0), (near, 0.6)):
        joints = np.einsum("mij,mkj->mki", cam_R, b.joints_cam()) + C[:, None]
        joints[:, :, 2] -= drop
        people.append((joints, b.frames))
    assert floor_of_planted_feet(people, 30.0) == pytest.approx(-0.3, abs=0.02)     # the two averaged
    assert floor_of_planted_feet([(*p, s) for p, s in zip(people, seen)], 30.0) == pytest.approx(0.0, abs=0.01)


def test_a_short_clip_gets_its_pitch_from_people_along_a_line():
    """A street clip of five frames: four people straight ahead at 4-13 m, the camera 1.6 m up looking
    6 deg down and taken as level. Too short to see a foot stay, and the feet lie along a line (no
    plane's tilt across it is fixed): their slope along it gives the pitch, and the camera its height."""
    F = 5
    true_R = np.tile(LEVEL @ _rot_x(-6), (F, 1, 1))
    C = np.tile([0.0, 0.0, 1.6], (F, 1))
    spots = [(0.9, 4), (0.7, 8.5), (0.2, 9), (-0.1, 13)]
    bodies = [_standing(k, range(F), xy, true_R, C) for k, xy in enumerate(spots)]
    camera = CameraEstimate(R=np.tile(LEVEL, (F, 1, 1)), t=np.zeros((F, 3)), valid=np.ones(F, bool), static=True,
                            intrinsics=np.array([800, 800, 320, 180.0]))
    result = _compose(camera, bodies, F)
    assert result.extra["gravity"]["used"] == "feet along a line"
    assert np.degrees(np.arcsin(result.camera.R[0, 2, 2])) == pytest.approx(-6, abs=0.5)
    assert result.camera.t[0, 2] == pytest.approx(1.6, abs=0.05)
    for person in result.people:
        assert np.abs(person.joints_world[:, [10, 11], 2].min(axis=1)).max() < 0.1


def test_the_floor_slope_along_feet_needs_feet_spread_along_the_line():
    from tram_engine.world.contacts import floor_slope_along_feet

    def feet_at(ys, slope):
        joints = np.ones((len(ys), 24, 3))
        for j, above in ABOVE_SOLE.items():
            joints[:, j] = np.column_stack([0.05 * np.sin(ys), ys, slope * ys + above])
        return joints

    up = floor_slope_along_feet(feet_at(np.linspace(4, 13, 16), 0.1))
    assert angle_deg(up, [0, -0.1, 1.0]) < 0.5           # rises 10 cm a metre away from the camera
    assert floor_slope_along_feet(feet_at(np.linspace(4, 5.5, 16), 0.1)) is None


@pytest.mark.parametrize("frames", [5, 40])
def test_a_person_sized_wrong_is_scaled_onto_the_floor_the_others_stand_on(frames):
    """Four people before a level camera 1.6 m up, feet in view; the body stage made the one at 10 m, amid the
    others, 10% too large
    (an adult's height for a shorter woman), so she stands 10% too far, her soles 0.16 m under the
    floor. Scaled about the camera onto the others' floor, she keeps her place in the picture and
    gets her height back. A five-frame clip (every sole) and a 40-frame one (planted soles)."""
    cam_R, C = np.tile(LEVEL, (frames, 1, 1)), np.tile([0.0, 0.0, 1.6], (frames, 1))
    too_large = 1.1
    # Her true body (1.75 / 1.1 m) at (0.1, 10), scaled about the camera: the picture is the same.
    wrong = _standing(1, range(frames), (0.1 * too_large, 10 * too_large), cam_R, C,
                      rest=REST, floor_z=1.6 * (1 - too_large))
    bodies = [_standing(0, range(frames), (-1.5, 9), cam_R, C), wrong, _standing(2, range(frames), (1.5, 9), cam_R, C),
              _standing(3, range(frames), (0.0, 12), cam_R, C)]
    camera = CameraEstimate(R=cam_R.copy(), t=np.zeros((frames, 3)), valid=np.ones(frames, bool), static=True,
                            intrinsics=np.array([800, 800, 320, 180.0]))
    before = wrong.joints_cam()
    result = _compose(camera, bodies, frames)
    assert result.camera.t[0, 2] == pytest.approx(1.6, abs=0.02)
    assert result.extra["people_put_on_floor"] == {"person_1": pytest.approx(1 / too_large, rel=0.01)}
    assert [w for w in result.warnings if "onto the floor" in w] == [
        "person_1: scaled 9% smaller and nearer about the camera, onto the floor the others stand on "
        f"(now {stature(result.people[1].rest_joints):.2f} m head to foot)"]
    her = result.people[1]
    assert np.abs(her.joints_world[:, [10, 11], 2].min(axis=1)).max() < 0.03
    assert np.ptp(her.rest_joints[:, 1]) == pytest.approx(np.ptp(REST[:, 1]) / too_large, rel=0.01)
    np.testing.assert_allclose(her.joints_cam / her.joints_cam[..., 2:], before / before[..., 2:], atol=1e-9)
    assert check_consistency(her) < 1e-9
    for other in (result.people[0], *result.people[2:]):
        assert np.ptp(other.rest_joints[:, 1]) == pytest.approx(np.ptp(REST[:, 1]))
    # With one other person it is not known whose size is wrong: nobody moves.
    assert "people_put_on_floor" not in _compose(camera, bodies[:2], frames).extra
