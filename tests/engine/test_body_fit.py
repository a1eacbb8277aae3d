"""Skeleton fitting, root translation, people-based scale, floor and contacts."""

import numpy as np
import pytest

from conftest import shared_data
from helpers.synthetic import random_rotations
from tram_engine.body.lite import bridge_rotations, root_translation, smooth_rotations, turned_round
from tram_engine.body.skeleton_fit import fit_skeleton, stature
from tram_engine.geometry import rx, rz
from tram_engine.skeleton import forward_kinematics, template_rest_joints
from tram_engine.world.contacts import floor_from_feet, foot_contacts, smooth_root_and_plant, sole_heights
from tram_engine.world.people_scale import scale_from_people


def test_fit_recovers_posed_joints_exactly(rng):
    rest = template_rest_joints(1.8) * np.array([1.05, 1.0, 0.9])   # not the template's proportions
    R = random_rotations(rng, (20, 24), max_angle=0.8)
    targets, _ = forward_kinematics(rest, R, rng.normal(size=(20, 3)))
    fitted_rest, fitted_R, offset = fit_skeleton(targets)
    posed, _ = forward_kinematics(fitted_rest, fitted_R, offset)
    np.testing.assert_allclose(posed, targets, atol=1e-6)


def test_humanml3d_joints_fit_within_20mm():
    joints = np.load(shared_data("human_motion", "humanml3d_sample", "new_joints__012314.npy")).astype(float)
    targets = np.zeros((len(joints), 24, 3))
    targets[:, :22] = joints
    targets[:, 22] = joints[:, 20] + 0.35 * (joints[:, 20] - joints[:, 18])   # no hand joints in HumanML3D
    targets[:, 23] = joints[:, 21] + 0.35 * (joints[:, 21] - joints[:, 19])
    rest, R, offset = fit_skeleton(targets)
    posed, _ = forward_kinematics(rest, R, offset)
    error = np.linalg.norm(posed[:, :22] - joints, axis=-1)
    assert error.mean() <= 0.020
    assert 1.4 < stature(rest) < 2.1


def test_height_option_scales_the_skeleton(rng):
    targets, _ = forward_kinematics(template_rest_joints(), random_rotations(rng, (5, 24), 0.3))
    rest, _, _ = fit_skeleton(targets, height_m=1.62)
    assert stature(rest) == pytest.approx(1.62)


def test_twist_cue_sets_the_forearm_roll(rng):
    rest = template_rest_joints()
    R = np.broadcast_to(np.eye(3), (1, 24, 3, 3)).copy()
    R[0, 18] = rx(0.9)   # left forearm rolled about its own axis (+X): invisible in joint positions
    targets, G = forward_kinematics(rest, R)
    palm = (G[:, 18] @ np.array([0, 0, 1.0]))   # the rolled palm direction
    _, fitted, _ = fit_skeleton(targets, cues={"left_palm": palm}, rest=rest)
    _, G_fit = forward_kinematics(rest, fitted)
    np.testing.assert_allclose(G_fit[:, 18], G[:, 18], atol=1e-6)
    _, no_cue, _ = fit_skeleton(targets, rest=rest)
    _, G_nc = forward_kinematics(rest, no_cue)
    assert not np.allclose(G_nc[:, 18], G[:, 18], atol=1e-3)


def test_root_translation_from_projection(rng):
    posed = rng.normal(scale=0.4, size=(3, 14, 3))
    t = np.array([[0.3, -0.2, 4.0], [0.0, 0.1, 2.5], [-1.0, 0.4, 7.0]])
    K = (800.0, 810.0, 320.0, 240.0)
    X = posed + t[:, None]
    uv = np.stack([K[0] * X[..., 0] / X[..., 2] + K[2], K[1] * X[..., 1] / X[..., 2] + K[3]], -1)
    np.testing.assert_allclose(root_translation(posed, uv, np.ones((3, 14)), K), t, atol=1e-9)
    # A zoom: each frame through its own focal. With the first frame's focal alone the depths are off
    # by the zoom (here 1.4x on the last frame).
    zoom = np.array([1.0, 1.2, 1.4])
    K_frames = np.array([[K[0] * z, K[1] * z, K[2], K[3]] for z in zoom])
    uv = np.stack([K_frames[:, 0, None] * X[..., 0] / X[..., 2] + K[2],
                   K_frames[:, 1, None] * X[..., 1] / X[..., 2] + K[3]], -1)
    np.testing.assert_allclose(root_translation(posed, uv, np.ones((3, 14)), K_frames), t, atol=1e-9)
    assert root_translation(posed, uv, np.ones((3, 14)), K)[2, 2] == pytest.approx(7.0 / 1.4, rel=0.05)


def test_rotation_smoothing_keeps_constant_and_damps_noise(rng):
    frames = np.arange(30)
    base = random_rotations(rng, (1, 24), 1.0).repeat(30, 0)
    np.testing.assert_allclose(smooth_rotations(base, frames, 1.0), base, atol=1e-9)
    noisy = base @ random_rotations(rng, (30, 24), 0.1)
    smoothed = smooth_rotations(noisy, frames, 1.5)
    err = lambda A: np.linalg.norm(A - base, axis=(-1, -2)).mean()  # noqa: E731
    assert err(smoothed) < err(noisy)


def _angles_deg(A, B):
    return np.degrees(np.arccos(np.clip((np.trace(np.einsum("nji,njk->nik", A, B), axis1=1, axis2=2) - 1) / 2, -1, 1)))


def test_a_body_turned_round_for_two_frames_is_bridged_and_a_fast_turn_is_left():
    """A walker turning 5 degrees a frame whom the pose model shows facing the other way at frames
    20-21; a spinning dancer at 30 degrees a frame (900 a second at 30 fps) is a real turn."""
    frames = np.arange(40)
    walker = np.stack([rz(np.radians(5.0 * k)) for k in frames])
    seen = walker.copy()
    seen[20:22] = np.einsum("ij,njk->nik", rz(np.pi), walker[20:22])
    bad = turned_round(seen, frames)
    assert np.flatnonzero(bad).tolist() == [20, 21]
    bridged = bridge_rotations(np.repeat(seen[:, None], 3, axis=1), frames, bad)[:, 0]
    assert _angles_deg(bridged, walker).max() < 0.01          # the blend of frames 19 and 22 is the turn between
    spinner = np.stack([rz(np.radians(30.0 * k)) for k in frames])
    assert not turned_round(spinner, frames).any()
    # a flip at the edge of a run, its run two frames long: nothing to judge it by
    assert not turned_round(seen[19:21], frames[19:21]).any()


def _walker(n=60, scale=1.0, height=1.5):
    """World joints of a person walking along +Y with the left foot planted on frames 0..29."""
    rest = template_rest_joints()
    R = np.broadcast_to(np.eye(3), (n, 24, 3, 3)).copy()
    R[:, 0] = rx(np.pi / 2)   # stand up in the Z-up world
    transl = np.zeros((n, 3))
    transl[:, 1] = np.linspace(0, 2, n)
    joints, _ = forward_kinematics(rest, R, transl)
    return joints - np.array([0, 0, sole_heights(joints).min()])   # the lowest sole on z = 0


def test_scale_from_feet_on_the_floor():
    world = _walker()
    n = len(world)
    cam_C = np.stack([np.linspace(-1, 1, n), np.full(n, -3.0), np.full(n, 1.5)], 1)
    cam_R = np.tile(np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]), (n, 1, 1))
    joints_cam = np.einsum("mji,mkj->mki", cam_R, world - cam_C[:, None])
    true_scale = 2.5
    est, diag = scale_from_people([(cam_R, cam_C / true_scale, joints_cam)], floor_known=True)
    assert est.source == "people:floor" and est.scale == pytest.approx(true_scale, rel=1e-6)


def test_the_sliding_scale_pools_every_persons_planted_feet():
    """Three people standing still while the camera walks past; the third's feet are misread (they
    drift against the camera's path as fast as it moves). Alone it gives a wrong scale; pooled with
    the others, the right one."""
    n = 30
    cam_C = np.stack([np.linspace(0, 2, n), np.full(n, -3.0), np.full(n, 1.5)], 1)
    cam_R = np.tile(np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]), (n, 1, 1))
    true_scale = 2.5

    def view(offset, drift=0.0):
        world = np.repeat(_walker()[:1], n, axis=0) + offset
        world = world + drift * (cam_C - cam_C[0])[:, None]
        return cam_R, cam_C / true_scale, np.einsum("mji,mkj->mki", cam_R, world - cam_C[:, None])

    people = [view([0.0, 0.0, 0.0]), view([1.0, 1.0, 0.0]), view([-1.0, 2.0, 0.0], drift=-1.0)]
    alone, _ = scale_from_people(people[2:], floor_known=False)
    pooled, diag = scale_from_people(people, floor_known=False)
    assert alone.scale == pytest.approx(2 * true_scale, rel=1e-6)
    assert pooled.source == "people:foot-sliding" and pooled.scale == pytest.approx(true_scale, rel=1e-6)
    assert diag["people_pooled"] == 3


def test_floor_tilt_from_feet(rng):
    world = _walker(80)
    world[:, :, 0] += np.sin(np.linspace(0, 3, 80))[:, None]   # wander sideways: the feet cover an area
    tilt = rx(0.15)
    tilted = world @ tilt.T
    n, d = floor_from_feet(tilted)
    np.testing.assert_allclose(n, tilt @ np.array([0, 0, 1.0]), atol=1e-6)


def test_contacts_need_low_and_slow_feet():
    world = _walker(40)
    frames = np.arange(40)
    contacts = foot_contacts(world, frames, fps=30.0)
    assert not contacts.any()      # gliding at 1.5 m/s: no foot is planted
    still = np.repeat(world[:1], 40, axis=0)
    assert foot_contacts(still, frames, fps=30.0).all()
    lifted = still.copy()
    lifted[:, [7, 10], 2] += 0.2
    c = foot_contacts(lifted, frames, fps=30.0)
    assert not c[:, 0].any() and c[:, 1].all()
    np.testing.assert_allclose(sole_heights(still)[:, 0], 0.0, atol=1e-9)


def _standing_person(n, rng, depth_jitter_m, lift):
    """A person standing still (camera frame = world frame), the body pushed along the viewing ray by
    depth noise that wanders over a few frames, as a monocular fit does, and lifted by `lift` (M,) metres."""
    from scipy.ndimage import gaussian_filter1d

    from tram_engine.world import compose_person

    rest = template_rest_joints()
    R = np.broadcast_to(np.eye(3), (n, 24, 3, 3)).copy()
    R[:, 0] = rx(np.pi / 2)
    base, _ = forward_kinematics(rest, R[:1])
    ray = np.array([0.0, 0.94, -0.34])          # a camera 1 m above the pelvis, 3 m away, looking down
    noise = gaussian_filter1d(rng.normal(size=n), 2.0)
    transl = (depth_jitter_m * noise / noise.std())[:, None] * ray + np.column_stack([np.zeros((n, 2)), lift])
    transl[:, 2] -= sole_heights(base).min()
    eye = np.broadcast_to(np.eye(3), (n, 3, 3))
    return compose_person(0, np.arange(n), R, transl, rest, eye, np.zeros((n, 3)))


def test_a_jittering_planted_stance_is_put_on_the_floor(rng):
    # 12 cm of depth noise: the feet move 0.8 m/s frame to frame (as on the tennis clip), and frame-to-frame
    # speeds find both feet planted on only 64% of the frames; over 1/3 s the noise averages out.
    person = _standing_person(90, rng, 0.12, np.full(90, 0.06))
    smooth_root_and_plant(person, fps=30.0)
    lower = sole_heights(person.joints_world).min(axis=1)
    assert np.mean(np.abs(lower) < 0.05) >= 0.97
    assert person.contacts.all(axis=1).mean() >= 0.8


def test_a_jump_stays_in_the_air(rng):
    t = np.arange(90) / 30.0
    lift = np.clip(0.3 - 4.9 * (t - 1.5) ** 2, 0, None)   # 0.5 s in the air, 30 cm high at the top
    person = _standing_person(90, rng, 0.005, lift)
    smooth_root_and_plant(person, fps=30.0)
    lower = sole_heights(person.joints_world).min(axis=1)
    assert lower[45] > 0.2           # root smoothing (TRAM's sigma 3) takes a few cm off the top
    assert np.abs(lower[:25]).max() < 0.03 and np.abs(lower[-25:]).max() < 0.03
    assert not person.contacts[40:50].any()


def _ankle_x(person):
    """The left ankle's x, and its linear trend (slope m/frame, intercept)."""
    x = person.joints_world[:, 7, 0]
    return x, np.polyfit(np.arange(len(x)), x, 1)


def test_a_skating_stance_is_locked_and_a_steady_drift_is_kept(rng):
    """A person standing still whose fitted body skates 6 cm back and forth at 1 Hz and drifts
    0.2 m/s along x (a trend the camera path owns): the skating goes, the drift stays."""
    n = 120
    person = _standing_person(n, rng, 0.0, np.zeros(n))
    t = np.arange(n) / 30.0
    shift = np.column_stack([0.06 * np.sin(2 * np.pi * t) + 0.2 * t, np.zeros(n)])
    person.joints_world[:, :, :2] += shift[:, None]
    person.transl_world[:, :2] += shift
    x, trend = _ankle_x(person)
    skate_before = np.abs(x - np.polyval(trend, np.arange(n)))[20:100].max()
    smooth_root_and_plant(person, fps=30.0)
    x, trend_after = _ankle_x(person)
    skate_after = np.abs(x - np.polyval(trend_after, np.arange(n)))[20:100].max()
    assert skate_before > 0.055 and skate_after < 0.4 * skate_before
    assert trend_after[0] * 30.0 == pytest.approx(0.2, abs=0.01)          # the drift is left
    from tram_engine.world.contacts import check_consistency

    assert check_consistency(person) < 1e-9
