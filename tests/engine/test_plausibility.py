"""The real-footage checks on made-up results: a plausible walk passes every check, and each
breaker breaks exactly the check it is made for."""

import copy

import numpy as np
import pytest

from tram_engine.contract import CameraTrack, PersonTrack, Result, Source
from tram_engine.conventions import project_points
from tram_engine.metrics.plausibility import (
    LIMITS, Keypoints2D, evaluate, format_verdict, judge, measure, measured_telephoto, stature, windowed_speed,
)
from tram_engine.skeleton import template_rest_joints

FPS, N, W, H = 30.0, 150, 1280, 720
WALK_MPS, STEP_S = 1.3, 0.5
DIRECT_JOINTS = (1, 2, 4, 5, 7, 8, 10, 11, 16, 17, 18, 19, 20, 21)


def _foot_track(side: int, t: np.ndarray) -> np.ndarray:
    """Ground position of one foot: planted for half of each stride, swung forward in the other half."""
    stride = 2 * STEP_S
    phase = (t + side * STEP_S) / stride
    k, f = np.floor(phase), phase % 1.0
    planted_x = k * stride * WALK_MPS
    x = np.where(f < 0.5, planted_x, planted_x + (f - 0.5) * 2 * stride * WALK_MPS)
    lift = np.where(f < 0.5, 0.0, 0.12 * np.sin((f - 0.5) * 2 * np.pi))
    return np.stack([x, np.full_like(x, 0.1 if side == 0 else -0.1), lift], 1)


def walking_result() -> Result:
    """A 1.70 m person walking at 1.3 m/s along +x, filmed from 5 m by a camera following at 1.5 m (her
    feet in the picture)."""
    t = np.arange(N) / FPS
    rest = template_rest_joints()
    standing = rest[:, [0, 2, 1]] * np.array([1, -1, 1])         # SMPL Y-up -> world Z-up, facing -y
    standing[:, 2] -= min(standing[7, 2] - 0.07, standing[10, 2] - 0.02)
    joints = np.repeat(standing[None], N, 0)
    joints[:, :, 0] += WALK_MPS * t[:, None]
    for side, (ankle, toe) in enumerate(((7, 10), (8, 11))):
        foot = _foot_track(side, t)
        joints[:, ankle] = foot + [0, 0, 0.07]
        joints[:, toe] = foot + [0.14, 0, 0.02]
    R = np.repeat(np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])[None], N, 0)   # looking along +y, level
    C = np.stack([WALK_MPS * t, np.full(N, -5.0), np.full(N, 1.5)], 1)
    eye = np.repeat(np.eye(3)[None], N, 0)
    person = PersonTrack(
        track_id=0, frames=np.arange(N), global_orient_world=eye.copy(), global_orient_cam=eye.copy(),
        body_pose=np.repeat(eye[:, None], 23, 1), betas=np.zeros((N, 10)), transl_world=joints[:, 0].copy(),
        transl_cam=np.zeros((N, 3)), joints_world=joints, joints_cam=np.zeros_like(joints),
        confidence=np.ones(N), contacts=np.zeros((N, 2), bool), rest_joints=rest, body_model="skeleton",
        name="person_0")
    camera = CameraTrack(intrinsics=np.array([900.0, 900.0, W / 2, H / 2]), R=R, t=C, valid=np.ones(N, bool),
                         scale=1.0, scale_source="people:floor", focal_source="estimated:search")
    return Result(Source("walk.mp4", FPS, W, H, N, (0, N)), camera, [person], take="walk",
                  extra={"scale": {"floor_scale": 1.0, "sliding_scale": 1.05}, "camera_stats": {}})


def keypoints_of(result: Result, offset_px: float = 0.0) -> dict:
    p, c = result.people[0], result.camera
    uv = project_points(p.joints_world[:, list(DIRECT_JOINTS)], c.R, c.t, c.intrinsics) + [0.0, offset_px]
    return {0: Keypoints2D(p.frames, uv, np.ones(uv.shape[:2]), DIRECT_JOINTS)}


def _names(result: Result, offset_px: float = 0.0) -> list:
    return evaluate(result, keypoints_of(result, offset_px))[1].names()


def test_the_plausible_walk_passes_every_check():
    result = walking_result()
    numbers, verdict = evaluate(result, keypoints_of(result))
    assert verdict.ok, format_verdict(numbers, verdict)
    person, cam = numbers["people"][0], numbers["camera"]
    assert person["height_m"] == pytest.approx(1.70, abs=1e-6)
    assert person["root_speed_median_mps"] == pytest.approx(WALK_MPS, rel=1e-6)
    assert 0.7 < person["contact_share"] < 0.95        # a walker always has a foot down, less the hand-overs
    assert person["contact_foot_height_m"] == pytest.approx(0.0, abs=1e-6)
    assert person["reprojection_px"] == pytest.approx(0.0, abs=1e-6)
    assert cam["speed_median_mps"] == pytest.approx(WALK_MPS, rel=1e-6)
    assert cam["hfov_deg"] == pytest.approx(np.degrees(2 * np.arctan(640 / 900)))
    assert cam["height_m"] == pytest.approx(1.5) and cam["pitch_deg"] == pytest.approx(0.0, abs=1e-9)
    assert cam["scale_spread"] == pytest.approx(1.05)


def _break(fn):
    result = walking_result()
    fn(result)
    return result


BREAKERS = {
    "person_height": lambda r: setattr(r.people[0], "rest_joints", r.people[0].rest_joints * 1.3),
    "root_speed": lambda r: r.people[0].joints_world[:, 0].__iadd__(
        np.stack([8.0 * np.arange(N) / FPS, np.zeros(N), np.zeros(N)], 1)),
    "camera_speed": lambda r: r.camera.t.__iadd__(np.stack([5.0 * np.arange(N) / FPS, np.zeros(N), np.zeros(N)], 1)),
    "registered": lambda r: r.camera.valid.__setitem__(slice(20, None), False),
    "square_pixels": lambda r: r.camera.intrinsics.__setitem__(1, 900.0 * 1.1),
    "field_of_view": lambda r: r.camera.intrinsics.__setitem__(slice(0, 2), 3000.0),
    "scale_agreement": lambda r: r.extra["scale"].update(sliding_scale=2.0),
    "camera_height": lambda r: r.camera.t.__setitem__((slice(None), 2), 5.0),
    "feet_on_floor": lambda r: r.people[0].joints_world.__setitem__(
        (slice(None), slice(None), 2), r.people[0].joints_world[:, :, 2] + 0.5),
    "root_jump": lambda r: r.people[0].joints_world.__setitem__(50, r.people[0].joints_world[50] + [2.0, 0, 0]),
}


@pytest.mark.parametrize("check", sorted(BREAKERS))
def test_each_breaker_fails_exactly_its_check(check):
    assert _names(_break(BREAKERS[check])) == [check]


def test_feet_that_never_stop_fail_only_the_contact_check():
    def sliding_feet(r):
        j = r.people[0].joints_world
        for joint, (dx, dz) in {7: (0.0, 0.07), 10: (0.14, 0.02), 8: (0.0, 0.07), 11: (0.14, 0.02)}.items():
            j[:, joint] = j[:, 0] * [1, 0, 0] + [dx, 0.1 if joint in (7, 10) else -0.1, dz]
    assert _names(_break(sliding_feet)) == ["foot_contact"]


def test_feet_below_the_frame_are_not_judged_on_the_floor():
    # Filmed from 2 m, her feet are below the picture's edge: the pose model guessed them, so soles
    # 0.3 m under the floor there say nothing (the nearest woman of a street clip), nor does whether
    # they are planted.
    def close_and_sunk(r):
        r.camera.t[:, 1] = -2.0
        r.people[0].joints_world[:, :, 2] -= 0.3
    result = _break(close_and_sunk)
    numbers, verdict = evaluate(result)
    person = numbers["people"][0]
    assert "contact_share" not in person and "contact_within_10cm" not in person
    assert "feet_on_floor" not in verdict.names() and "foot_contact" not in verdict.names()
    # The same sunk feet seen from 5 m, inside the picture, fail the check.
    assert "feet_on_floor" in evaluate(_break(lambda r: r.people[0].joints_world.__setitem__(
        (slice(None), slice(None), 2), r.people[0].joints_world[:, :, 2] - 0.3)))[1].names()


def test_a_runner_is_not_judged_by_foot_contact():
    def running(r):
        j = r.people[0].joints_world
        j[:, :, 0] += 2.5 * np.arange(N)[:, None] / FPS        # 3.8 m/s, feet never still
    names = _names(_break(running))
    assert "foot_contact" not in names and "root_speed" not in names


def test_a_body_drawn_off_the_person_fails_the_reprojection_check():
    result = walking_result()
    box_h = np.ptp(keypoints_of(result)[0].uv[0, :, 1])
    assert _names(result, offset_px=0.3 * box_h) == ["reprojection"]
    assert _names(result, offset_px=0.05 * box_h) == []


def test_a_portrait_phone_is_judged_along_its_long_side():
    result = walking_result()
    result.source.width, result.source.height = 1080, 1920
    result.camera.intrinsics[:] = [1962.0, 1962.0, 540.0, 960.0]      # a phone held upright: 31 deg across
    cam = measure(result)["camera"]
    assert cam["hfov_deg"] < 35 and 50 < cam["fov_long_deg"] < 60
    assert "field_of_view" not in judge(measure(result)).names()


def test_a_user_focal_is_not_judged_by_the_field_of_view():
    result = _break(BREAKERS["field_of_view"])
    result.camera.focal_source = "user"
    assert _names(result) == []


def test_a_telephoto_lens_the_camera_measured_passes_and_a_loose_one_does_not():
    result = _break(BREAKERS["field_of_view"])        # 3000 px: 24 degrees across 1280 px
    result.camera.focal_source = "estimated:rotation"
    result.extra["camera_stats"] = {"focal_consistent_px": [2700.0, 3300.0], "focal_consistent_open": [False, False]}
    cam = measure(result)["camera"]
    assert measured_telephoto(cam) and cam["fov_long_consistent_deg"][1] == pytest.approx(26.6, abs=0.1)
    assert _names(result) == []
    # The motion fits a phone's lens as well (1500 px, 46 degrees): the narrow lens is not measured.
    result.extra["camera_stats"]["focal_consistent_px"] = [1500.0, 3300.0]
    assert not measured_telephoto(measure(result)["camera"]) and _names(result) == ["field_of_view"]
    # ... nor where the widest lens the search tried still fits.
    result.extra["camera_stats"] = {"focal_consistent_px": [2700.0, 3300.0], "focal_consistent_open": [True, False]}
    assert _names(result) == ["field_of_view"]


def test_a_static_camera_is_not_judged_by_speed_or_registration():
    result = _break(BREAKERS["camera_speed"])
    result.camera.static = True
    result.camera.valid[:] = False
    assert _names(result) == []


def test_a_failure_the_result_warned_about_counts_as_warned():
    result = _break(BREAKERS["square_pixels"])
    verdict = evaluate(result)[1]
    assert [f.warned for f in verdict.findings] == [False] and "silent: square_pixels" in verdict.summary()
    result.warnings.append("bundle adjustment gave fx/fy = 0.91: pixels are not square")
    verdict = evaluate(result)[1]
    assert [f.warned for f in verdict.findings] == [True] and "warned: square_pixels" in verdict.summary()


def test_stature_follows_the_rest_skeleton():
    assert stature(template_rest_joints()) == pytest.approx(1.70)
    # the soles' offsets below the foot joints are an adult's, so a child's stature reads 1-2% long
    assert stature(template_rest_joints(1.2)) == pytest.approx(1.2, rel=0.02)
    assert stature(template_rest_joints(2.2)) == pytest.approx(2.2, rel=0.02)


def test_windowed_speed_within_runs():
    x = np.zeros((10, 3))
    x[:, 0] = np.arange(10) * 0.1          # 0.1 m per frame
    frames = np.r_[0:5, 20:25]             # two runs: no speed across the gap
    speed = windowed_speed(x, frames, fps=30.0)
    assert speed == pytest.approx(np.full(10, 3.0))
    assert np.isnan(windowed_speed(x[:1], frames[:1], 30.0)).all()


def test_limits_are_the_documented_ones():
    assert LIMITS.height_m == (1.25, 1.9) and LIMITS.root_speed_p95_mps == 7.0
    assert LIMITS.camera_speed_p95_mps == 4.0 and LIMITS.fov_long_deg == (35.0, 100.0)
    assert LIMITS.root_jump_pct_width == 20.0 and LIMITS.fx_over_fy_tolerance == 0.02


def test_measure_copes_with_a_one_frame_person():
    result = walking_result()
    p = result.people[0]
    one = copy.deepcopy(p)
    for name in ("frames", "global_orient_world", "global_orient_cam", "body_pose", "betas", "transl_world",
                 "transl_cam", "joints_world", "joints_cam", "confidence", "contacts"):
        setattr(one, name, getattr(p, name)[:1])
    result.people = [one]
    numbers = measure(result)
    assert numbers["people"][0]["frames"] == 1 and "root_speed_p95_mps" not in numbers["people"][0]


def test_the_pipeline_turns_every_silent_failure_into_a_specific_warning():
    from tram_engine.pipeline import _say_what_is_implausible

    result = _break(BREAKERS["camera_height"])
    _say_what_is_implausible(result, keypoints_of(result))
    assert result.warnings == ["implausible camera_height (camera): 5, plausible 0.2-3 m"]
    assert result.extra["checks"]["summary"] == "FAIL (silent: camera_height)"
    verdict = evaluate(result, keypoints_of(result))[1]
    assert verdict.names() == ["camera_height"] and not verdict.silent
