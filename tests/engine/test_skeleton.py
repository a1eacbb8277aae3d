import numpy as np

from helpers.synthetic import random_rotations
from tram_engine.geometry import rx, rz
from tram_engine.skeleton import (SMPL_JOINT_NAMES, SMPL_PARENTS, forward_kinematics, local_from_global,
                                  template_rest_joints)


def test_tree_matches_tram_kintree():
    assert SMPL_PARENTS == (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21)
    assert len(SMPL_JOINT_NAMES) == 24 and SMPL_JOINT_NAMES[16] == "left_shoulder"
    assert all(SMPL_PARENTS[j] < j for j in range(1, 24))


def test_zero_pose_gives_rest_and_translation_adds():
    rest = template_rest_joints()
    P, G = forward_kinematics(rest, np.broadcast_to(np.eye(3), (24, 3, 3)), np.array([1.0, 2.0, 3.0]))
    np.testing.assert_allclose(P, rest + [1, 2, 3])
    np.testing.assert_allclose(G, np.broadcast_to(np.eye(3), (24, 3, 3)))


def test_root_rotation_rotates_everything_about_the_root():
    rest = template_rest_joints()
    R = np.broadcast_to(np.eye(3), (24, 3, 3)).copy()
    R[0] = rx(0.7)
    P, _ = forward_kinematics(rest, R)
    np.testing.assert_allclose(P, (rest - rest[0]) @ rx(0.7).T + rest[0], atol=1e-12)


def test_bone_lengths_are_preserved_and_local_inverts_global(rng):
    rest = template_rest_joints(1.8)
    R = random_rotations(rng, (5, 24))
    P, G = forward_kinematics(rest, R)
    for j in range(1, 24):
        p = SMPL_PARENTS[j]
        np.testing.assert_allclose(np.linalg.norm(P[:, j] - P[:, p], axis=-1), np.linalg.norm(rest[j] - rest[p]))
    np.testing.assert_allclose(local_from_global(G), R, atol=1e-12)


def test_elbow_rotation_moves_only_forearm_chain():
    rest = template_rest_joints()
    R = np.broadcast_to(np.eye(3), (24, 3, 3)).copy()
    R[18] = rz(1.0)  # left elbow bends in the body plane
    P, _ = forward_kinematics(rest, R)
    moved = np.flatnonzero(np.linalg.norm(P - rest, axis=1) > 1e-12)
    assert set(moved) == {20, 22}


def test_template_scales_with_height():
    a, b = template_rest_joints(1.7), template_rest_joints(1.87)
    np.testing.assert_allclose(b, a * 1.1)
    # a standing T-pose: head above pelvis above ankles, left side on +X
    assert a[15, 1] > a[0, 1] > a[7, 1] and a[16, 0] > 0 > a[17, 0]


def test_frame_runs_split_at_gaps():
    from tram_engine.skeleton import frame_runs

    runs = frame_runs(np.array([3, 4, 5, 9, 10, 20]))
    assert [(r.start, r.stop) for r in runs] == [(0, 3), (3, 5), (5, 6)]
