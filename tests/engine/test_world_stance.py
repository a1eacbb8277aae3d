"""Planted feet found from the 2D keypoints (still on their floor point, whatever the camera does)
and held by leg IK at one place, with the rest of the body untouched."""

from types import SimpleNamespace

import numpy as np

from tram_engine.contract.schema import PersonTrack
from tram_engine.conventions import project_points
from tram_engine.geometry import axis_angle_to_matrix
from tram_engine.metrics.plausibility import Keypoints2D
from tram_engine.skeleton import ABOVE_SOLE, forward_kinematics, template_rest_joints
from tram_engine.world.contacts import check_consistency
from tram_engine.world.foot_hold import hold_planted_feet
from tram_engine.world.stance import floor_points, planted_feet

LEVEL = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])     # OpenCV camera axes in the Z-up world, looking along +Y
K = np.array([500.0, 500.0, 320.0, 240.0])
UPRIGHT = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # SMPL's Y up onto the world's Z up


def test_floor_points_are_where_the_pixel_meets_the_plane():
    rng = np.random.default_rng(0)
    points = np.column_stack([rng.uniform(-2, 2, 5), rng.uniform(3, 8, 5), np.full(5, 0.07)])
    C = np.tile([0.3, 0.0, 1.6], (5, 1))
    R = np.tile(LEVEL, (5, 1, 1))
    uv = project_points(points[:, None], R, C, K)[:, 0]
    assert np.allclose(floor_points(uv, R, C, K, 0.07), points, atol=1e-9)
    above_horizon = np.array([[320.0, 100.0]])
    assert np.isnan(floor_points(above_horizon, R[:1], C[:1], K, 0.0)).all()


def _stepping_scene(camera_speed: float):
    """A body 5 m in front of the camera whose left foot stays put for 30 frames while the right foot
    swings forward 0.5 m and lifts; the camera walks sideways at camera_speed (m/frame). The body's
    3D joints slide away from the camera at 1 m/s, as a monocular body's depth can, so its feet are
    never slow in 3D: only the picture says which is planted."""
    M = 30
    frames = np.arange(M)
    C = np.column_stack([camera_speed * frames, np.zeros(M), np.full(M, 1.6)])
    R = np.tile(LEVEL, (M, 1, 1))
    J = np.zeros((M, 24, 3))
    J[:, :, 1] = 5.0
    J[:, 16] = [0.0, 5.0, 1.45]                          # a shoulder: the body's height in the picture
    J[:, 0] = [0.0, 5.0, 0.95]
    J[:, 7] = [-0.1, 5.0, ABOVE_SOLE[7]]
    J[:, 10] = [-0.1, 4.85, ABOVE_SOLE[10]]
    swing = np.sin(np.linspace(0, np.pi, M))
    J[:, 8] = np.column_stack([np.full(M, 0.1), 5.25 - 0.5 * frames / (M - 1), ABOVE_SOLE[8] + 0.2 * swing])
    J[:, 11] = J[:, 8] + [0.0, -0.15, ABOVE_SOLE[11] - ABOVE_SOLE[8]]
    joints = (7, 8, 10, 11, 16)
    uv = project_points(J[:, list(joints)], R, C, K)
    seen = Keypoints2D(frames, uv, np.ones((M, len(joints))), joints)
    sliding = J + np.outer(frames / 30.0, [0.0, 1.0, 0.0])[:, None]
    return SimpleNamespace(frames=frames, joints_world=sliding), seen, R, C


def test_the_foot_that_stays_on_its_floor_spot_is_planted_and_the_swinging_one_is_not():
    for camera_speed in (0.0, 0.05):         # a camera walking 1.5 m/s sees the planted foot slide in the picture
        person, seen, R, C = _stepping_scene(camera_speed)
        stance = planted_feet(person, seen, R, C, K, fps=30.0)
        assert stance[:, 0].all(), camera_speed
        assert not stance[5:25, 1].any(), camera_speed


def test_a_foot_whose_keypoints_are_unseen_is_not_planted():
    person, seen, R, C = _stepping_scene(0.0)
    seen.visibility[:, 0] = 0.0              # the left ankle
    assert not planted_feet(person, seen, R, C, K, fps=30.0)[:, 0].any()


def _jittery_person(M=24, seed=1):
    rest = template_rest_joints(1.75)
    rng = np.random.default_rng(seed)
    local = np.tile(np.eye(3), (M, 24, 1, 1))
    local[:, 0] = UPRIGHT
    for j in (1, 2, 4, 5, 7, 8, 16, 17):
        local[:, j] = axis_angle_to_matrix(rng.normal(0, 0.05, (M, 3)) + [0.1, 0, 0])
    transl = np.column_stack([rng.normal(0, 0.01, M), np.full(M, 5.0), np.full(M, 0.9)])
    joints, _ = forward_kinematics(rest, local, transl)
    return PersonTrack(track_id=0, frames=np.arange(M), global_orient_world=local[:, 0].copy(),
                       global_orient_cam=local[:, 0].copy(), body_pose=local[:, 1:].copy(), betas=np.zeros((M, 10)),
                       transl_world=transl, transl_cam=transl.copy(), joints_world=joints, joints_cam=joints.copy(),
                       confidence=np.ones(M), contacts=np.zeros((M, 2), bool), rest_joints=rest, body_model="skeleton")


def test_a_held_foot_stays_at_one_place_and_nothing_else_moves():
    person = _jittery_person()
    before = person.joints_world.copy()
    stance = np.zeros((24, 2), bool)
    stance[6:16, 0] = True
    hold_planted_feet(person, stance)
    left_ankle, left_toe = person.joints_world[6:16, 7], person.joints_world[6:16, 10]
    assert np.ptp(left_ankle, axis=0).max() < 1e-6
    assert np.ptp(left_toe, axis=0).max() < 1e-6
    assert np.abs(before[6:16, 7] - left_ankle).max() > 0.01       # it did jitter before
    assert check_consistency(person) < 1e-9
    untouched = [j for j in range(24) if j not in (4, 7, 10)]       # the left knee, ankle and toe move
    assert np.abs(person.joints_world[:, untouched] - before[:, untouched]).max() < 1e-9
    assert np.abs(person.joints_world[:2] - before[:2]).max() < 1e-9        # beyond the fade
    assert np.abs(person.joints_world[20:] - before[20:]).max() < 1e-9
    # the camera-frame joints follow the same leg rotations
    assert np.allclose(person.joints_cam, person.joints_world, atol=1e-9)


def test_the_hold_fades_in_and_out_over_three_frames():
    """Outside a stance the ankle moves towards the held place by 3/4, 2/4 and 1/4 of the way (a hard
    switch would jump there in one frame), and the held place is the stance's median."""
    person = _jittery_person()
    stance = np.zeros((24, 2), bool)
    stance[8:18, 1] = True
    before = person.joints_world[:, 8].copy()
    held = np.median(before[8:18], axis=0)
    hold_planted_feet(person, stance)
    after = person.joints_world[:, 8]
    np.testing.assert_allclose(after[8:18], np.tile(held, (10, 1)), atol=1e-9)
    for frames, share in (((7, 18), 0.75), ((6, 19), 0.5), ((5, 20), 0.25), ((4, 21), 0.0)):
        for f in frames:
            np.testing.assert_allclose(after[f], before[f] + share * (held - before[f]), atol=1e-9)


def test_compose_world_holds_the_feet_the_keypoints_show_planted():
    from pathlib import Path

    from tram_engine.body.lite import BodyTrack
    from tram_engine.camera.base import CameraEstimate
    from tram_engine.pipeline import ReconstructOptions
    from tram_engine.world.scene import compose_world

    F = 45
    rest = template_rest_joints(1.75)
    steady = np.tile(np.eye(3), (F, 24, 1, 1))
    steady[:, 0] = np.diag([1.0, -1.0, -1.0])             # upright in the camera frame, facing it
    sole = min(rest[j, 1] - h for j, h in ABOVE_SOLE.items())
    transl = np.tile([0.0, 1.6 + sole, 5.0], (F, 1))
    jittery = steady.copy()
    rng = np.random.default_rng(3)
    for j in (1, 2, 4, 5):                                 # the legs shake by a few degrees, frame to frame
        jittery[:, j] = axis_angle_to_matrix(rng.normal(0, 0.06, (F, 3)))
    camera = CameraEstimate(R=np.tile(LEVEL, (F, 1, 1)), t=np.zeros((F, 3)), valid=np.ones(F, bool), static=True,
                            intrinsics=K)
    source = SimpleNamespace(fps=30.0, width=640, height=480, frame_count=F)
    joints = (1, 2, 4, 5, 7, 8, 10, 11, 16, 17)
    in_world = forward_kinematics(rest, steady, transl)[0][:, list(joints)] @ LEVEL.T
    uv = project_points(in_world, np.tile(LEVEL, (F, 1, 1)), np.zeros((F, 3)), K)
    seen = {1: Keypoints2D(np.arange(F), uv, np.ones((F, len(joints))), joints)}

    def ankle_spread(keypoints):
        body = BodyTrack(1, np.arange(F), jittery, transl, rest, np.ones(F))
        result = compose_world(camera, [body], source, Path("still.mp4"), (0, F), ReconstructOptions(), keypoints)
        person = result.people[0]
        return np.ptp(person.joints_world[5:40, 7], axis=0).max(), person.contacts

    shaking, _ = ankle_spread(None)
    held, contacts = ankle_spread(seen)
    assert contacts[5:40].all()
    assert held < 0.2 * shaking
