"""Clean-up: filters and IK on arrays, then foot locking in Blender on a synth scene's ground truth."""

import numpy as np
import pytest

import bpy
from helpers.blender_scene import pose_heads_world
from helpers.synthetic import random_result, random_rotations
from tram_blender.cleanup import feet, filters
from tram_blender.cleanup.bake import CleanupOptions, cleanup
from tram_blender.scene.actions import object_fcurves
from tram_blender.scene.take_props import store_contacts
from tram_blender.scene.build import BuildOptions, build_take
from tram_engine.geometry import matrix_to_quat, quat_to_matrix, rotation_angle
from tram_engine.metrics.human import foot_sliding
from tram_engine.skeleton import SMPL_JOINT_NAMES, forward_kinematics

FOOT = [7, 8, 10, 11]
FPS = 30.0


def test_butterworth_removes_jitter_without_lag(rng):
    t = np.arange(120) / FPS
    slow = np.sin(2 * np.pi * 0.7 * t)
    noisy = slow + rng.normal(scale=0.05, size=t.shape)
    out = filters.butterworth(noisy, 4.0, FPS)
    assert np.std((out - slow)[5:-5]) < 0.6 * np.std(noisy - slow)   # white noise: ~sqrt(4 Hz / 15 Hz) left
    lag = np.argmax(np.correlate(out - out.mean(), slow - slow.mean(), "full")) - (len(t) - 1)
    assert lag == 0
    assert filters.cutoff_for_strength(0.0, FPS) > filters.cutoff_for_strength(1.0, FPS) == pytest.approx(2.0)


def test_quaternion_smoothing_ignores_sign_flips(rng):
    angles = np.linspace(0, 2.0, 60)
    R = np.array([[[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]] for a in angles])
    jitter = random_rotations(rng, (60,), max_angle=0.03)
    q = matrix_to_quat(R @ jitter)
    q[::3] *= -1                       # same rotations, other hemisphere
    for method in ("butterworth", "one_euro"):
        out = filters.smooth_quaternions(q, FPS, 0.6, method)
        np.testing.assert_allclose(np.linalg.norm(out, axis=-1), 1.0)
        err_in = rotation_angle(np.swapaxes(R, 1, 2) @ quat_to_matrix(q))
        err_out = rotation_angle(np.swapaxes(R, 1, 2) @ quat_to_matrix(out))
        assert err_out[5:-5].mean() < 0.6 * err_in[5:-5].mean(), method


def test_two_bone_ik_reaches_and_keeps_lengths(rng):
    hip = rng.normal(size=(20, 3))
    knee = hip + [0, 0, -0.4] + rng.normal(scale=0.05, size=(20, 3))
    ankle = knee + [0.3, 0, -0.25]         # bent: every target below is within reach
    target = ankle + rng.normal(scale=0.03, size=(20, 3))
    D1, D2, new_knee = feet.two_bone_ik(hip, knee, ankle, target)
    new_ankle = new_knee + np.einsum("fij,fj->fi", D2 @ D1, ankle - knee)
    np.testing.assert_allclose(new_ankle, target, atol=1e-9)
    np.testing.assert_allclose(np.einsum("fij,fj->fi", D1, knee - hip), new_knee - hip, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(new_knee - hip, axis=1), np.linalg.norm(knee - hip, axis=1))


def test_lock_weights_blend_at_the_edges():
    flags = np.zeros(20, bool)
    flags[8:12] = True
    w, owner = feet.lock_weights(flags, 3)
    assert np.all(w[8:12] == 1) and np.all(w[:4] == 0) and np.all(w[16:] == 0)
    assert 0 < w[6] < w[7] < 1 and np.all(np.diff(w[11:16]) < 0) and set(owner[5:15]) == {0}


def scene_ground_truth(frames=60):
    from tram_engine.synth import plan
    from tram_engine.synth.motion import motion_file
    from tram_engine.synth.settings import SynthSettings

    settings = SynthSettings(frames=frames, fps=FPS)
    try:
        path = motion_file(settings.motion)
    except FileNotFoundError as exc:
        pytest.skip(str(exc))
    return plan.build_plan(settings, path).people[0]


def sliding_result(rng, person, amplitude=0.06):
    """The rendered scene's ground-truth person with a slow sideways drift of the whole body:
    the feet slide during contact while the pose is right."""
    F = len(person.joints)
    result = random_result(rng, num_frames=F, num_people=1)
    result.source.fps = FPS
    t = np.arange(F) / FPS
    drift = amplitude * np.stack([np.sin(2 * np.pi * 0.8 * t), np.cos(2 * np.pi * 0.5 * t), 0 * t], 1)
    p = result.people[0]
    p.global_orient_world, p.body_pose = person.rotations[:, 0], person.rotations[:, 1:]
    p.transl_world = person.transl + drift
    p.rest_joints = person.rest_joints
    p.joints_world, _ = forward_kinematics(person.rest_joints, person.rotations, p.transl_world)
    p.contacts = person.contacts
    return result


def heads(arm, frames):
    return pose_heads_world(arm, frames, SMPL_JOINT_NAMES)


def test_foot_lock_on_synth_ground_truth_contacts(clean_scene, rng):
    person = scene_ground_truth()
    result = sliding_result(rng, person)
    built = build_take(bpy.context, result, BuildOptions(frame_offset=1, background_video=False))
    arm = built.armatures[0]
    frames = result.people[0].frames + 1
    store_contacts(arm, frames, person.contacts)
    original = arm.animation_data.action
    before = heads(arm, frames)
    np.testing.assert_allclose(before, result.people[0].joints_world, atol=1e-4)
    action, info = cleanup(bpy.context, arm, CleanupOptions(foot_lock=True, blend_frames=3))
    assert arm.animation_data.action == action and action != original and original.users >= 1
    after = heads(arm, frames)
    slide_before = foot_sliding(before, person.contacts)
    slide_after = foot_sliding(after, person.contacts)
    others = [j for j in range(24) if j not in FOOT]
    moved = np.linalg.norm(after[:, others] - before[:, others], axis=-1).mean()
    print(f"foot sliding {slide_before:.2f} -> {slide_after:.2f} mm/frame "
          f"({100 * (1 - slide_after / slide_before):.1f}% less), other joints moved {1000 * moved:.2f} mm")
    assert person.contacts.sum() > 20 and info["locked_frames"][0] + info["locked_frames"][1] > 20
    assert slide_after <= 0.3 * slide_before
    assert moved < 0.01
    # Bone lengths: the legs are rotated, never stretched.
    np.testing.assert_allclose(np.linalg.norm(after[:, 4] - after[:, 1], axis=1),
                               np.linalg.norm(before[:, 4] - before[:, 1], axis=1), atol=1e-4)


def test_filter_and_floor_snap_are_non_destructive(clean_scene, rng):
    result = random_result(rng, num_frames=30, num_people=1)
    result.source.fps = FPS
    p = result.people[0]
    # A standing person 12 cm above the floor with jittery rotations.
    p.transl_world = np.tile([0.0, 0.0, 1.05], (30, 1))
    p.global_orient_world = np.broadcast_to(np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]), (30, 3, 3)).copy()
    p.body_pose = random_rotations(rng, (30, 23), max_angle=0.05)
    p.joints_world, _ = forward_kinematics(p.rest_joints, np.concatenate([p.global_orient_world[:, None],
                                                                         p.body_pose], 1), p.transl_world)
    p.contacts = np.ones((30, 2), bool)
    built = build_take(bpy.context, result, BuildOptions(frame_offset=1, background_video=False))
    arm = built.armatures[0]
    keys_before = [np.array([k.co for k in fc.keyframe_points]) for fc in object_fcurves(arm)]
    original = arm.animation_data.action
    frames = p.frames + 1
    before = heads(arm, frames)
    bpy.context.view_layer.objects.active = arm
    assert bpy.ops.tram.cleanup(foot_lock=False, filter_strength=0.8, floor_snap=True) == {"FINISHED"}
    after = heads(arm, frames)
    jitter = lambda x: np.abs(np.diff(x, 2, axis=0)).mean()   # noqa: E731
    assert jitter(after) < 0.5 * jitter(before)
    sole = np.minimum(after[:, [7, 8], 2] - feet.ANKLE_ABOVE_SOLE * 0.81, after[:, [10, 11], 2] - 0.02)
    assert abs(np.median(sole)) < 0.02 and np.median(before[:, [7, 8], 2]) - np.median(after[:, [7, 8], 2]) > 0.05
    arm.animation_data.action = original
    keys_after = [np.array([k.co for k in fc.keyframe_points]) for fc in object_fcurves(arm)]
    assert all(np.array_equal(a, b) for a, b in zip(keys_before, keys_after))
