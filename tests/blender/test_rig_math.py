"""The numbers behind the scene, checked without bpy against forward kinematics."""

import numpy as np
import pytest

from helpers.synthetic import random_rotations
from tram_blender.scene import rig_math
from tram_engine.geometry import quat_to_matrix
from tram_engine.skeleton import SMPL_PARENTS, forward_kinematics, template_rest_joints


def blender_like_heads(quats, root_loc, rest_zup, B):
    """Evaluate a rig the way Blender does: pose matrix = parent_pose @ rest_offset @ local."""
    M = len(quats)
    heads = np.zeros((M, 24, 3))
    for m in range(M):
        pose = [None] * 24
        for j in range(24):
            local = np.eye(4)
            local[:3, :3] = quat_to_matrix(quats[m, j])
            if j == 0:
                local[:3, 3] = root_loc[m]
            rest = np.eye(4)
            rest[:3, :3] = B[j]
            rest[:3, 3] = rest_zup[j]
            if j == 0:
                pose[j] = rest @ local
            else:
                p = SMPL_PARENTS[j]
                parent_rest = np.eye(4)
                parent_rest[:3, :3] = B[p]
                parent_rest[:3, 3] = rest_zup[p]
                pose[j] = pose[p] @ np.linalg.inv(parent_rest) @ rest @ local
            heads[m, j] = pose[j][:3, 3]
    return heads


def test_pose_channels_reproduce_forward_kinematics(rng):
    rest = template_rest_joints(1.75)
    R = random_rotations(rng, (6, 24), max_angle=1.0)
    transl = rng.normal(size=(6, 3))
    joints, _ = forward_kinematics(rest, R, transl)
    rest_zup = rig_math.rest_joints_zup(rest)
    _, _, B = rig_math.bone_rest_frames(rest_zup)
    quats, loc = rig_math.pose_bone_channels(R, joints, rest_zup, B)
    np.testing.assert_allclose(blender_like_heads(quats, loc, rest_zup, B), joints, atol=1e-9)


def test_bone_frames_are_rotations_pointing_at_children():
    rest_zup = rig_math.rest_joints_zup(template_rest_joints())
    heads, tails, B = rig_math.bone_rest_frames(rest_zup)
    np.testing.assert_allclose(np.einsum("jab,jac->jbc", B, B), np.broadcast_to(np.eye(3), (24, 3, 3)), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(B), 1.0)
    y = (tails - heads) / np.linalg.norm(tails - heads, axis=1, keepdims=True)
    np.testing.assert_allclose(B[:, :, 1], y, atol=1e-12)
    knee = 4
    np.testing.assert_allclose(tails[1], heads[knee])  # the left hip bone ends at the knee
    assert rest_zup[15, 2] > rest_zup[0, 2] > rest_zup[7, 2]  # the rest skeleton stands up in Z


def test_quaternions_stay_on_one_hemisphere(rng):
    rest = template_rest_joints()
    angles = np.linspace(0, 4 * np.pi, 40)
    R = np.broadcast_to(np.eye(3), (40, 24, 3, 3)).copy()
    R[:, 0] = [np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]) for a in angles]
    joints, _ = forward_kinematics(rest, R)
    rest_zup = rig_math.rest_joints_zup(rest)
    _, _, B = rig_math.bone_rest_frames(rest_zup)
    quats, _ = rig_math.pose_bone_channels(R, joints, rest_zup, B)
    assert np.all(np.sum(quats[1:] * quats[:-1], axis=-1) > 0)


@pytest.mark.parametrize("fps, expected", [(30.0, (30, 1.0)), (29.97, (30, 1.001)), (23.976, (24, 1.001)),
                                           (59.94, (60, 1.001)), (25.0, (25, 1.0))])
def test_fps_mapping(fps, expected):
    got = rig_math.fps_to_blender(fps)
    assert got[0] == expected[0] and got[1] == pytest.approx(expected[1])
    assert got[0] / got[1] == pytest.approx(fps, abs=1e-3)


def test_odd_fps_is_exact():
    fps, base = rig_math.fps_to_blender(12.345)
    assert fps / base == pytest.approx(12.345, rel=1e-9)


def test_camera_lens_landscape_and_portrait():
    land = rig_math.camera_lens([1000, 1000, 959.5, 539.5], 1920, 1080)
    assert land["sensor_fit"] == "HORIZONTAL" and land["lens"] == pytest.approx(18.75)
    assert land["shift_x"] == pytest.approx(0) and land["shift_y"] == pytest.approx(0)
    port = rig_math.camera_lens([1500, 1500, 539.5, 900.0], 1080, 1920)
    assert port["sensor_fit"] == "VERTICAL" and port["lens"] == pytest.approx(1500 * 36 / 1920)
    assert port["shift_y"] == pytest.approx((900.5 - 960) / 1920)
