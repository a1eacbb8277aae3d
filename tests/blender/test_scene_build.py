"""Scene building, checked by evaluating the rig and the camera inside Blender."""

from pathlib import Path

import numpy as np
import pytest
from bpy_extras.object_utils import world_to_camera_view
from mathutils import Vector

import bpy
from helpers.blender_scene import scene_snapshot
from helpers.synthetic import random_result
from tram_blender.scene import build as build_module
from tram_blender.scene.actions import object_fcurves
from tram_blender.scene.build import BuildOptions, build_take
from tram_engine.contract import load_result, save_result
from tram_engine.conventions import project_points
from tram_engine.skeleton import SMPL_JOINT_NAMES


def bone_heads_world(arm):
    return np.array([np.array(arm.matrix_world @ arm.pose.bones[n].head) for n in SMPL_JOINT_NAMES])


def max_joint_error(scene, result, built, offset):
    worst = 0.0
    for person, arm in zip(result.people, built.armatures):
        for i, frame in enumerate(person.frames):
            scene.frame_set(int(frame) + offset)
            worst = max(worst, np.abs(bone_heads_world(arm) - person.joints_world[i]).max())
    return worst


def test_bone_heads_match_world_joints_every_frame(clean_scene, rng):
    result = random_result(rng, num_frames=25)
    built = build_take(bpy.context, result, BuildOptions(frame_offset=1))
    assert len(built.armatures) == 2
    assert max_joint_error(clean_scene, result, built, 1) < 1e-4


def test_keys_go_through_this_blenders_action_api(clean_scene, rng):
    """4.4 and later: slotted actions (the only API in 5.0); 4.2/4.3: legacy Action.fcurves. Each way, the
    keys put every bone head on the result file's joints and sit in a group named after their bone."""
    result = random_result(rng, num_frames=12, num_people=1)
    built = build_take(bpy.context, result, BuildOptions(frame_offset=1))
    arm = built.armatures[0]
    action = arm.animation_data.action
    curves = object_fcurves(arm)
    assert len(curves) == 4 * len(SMPL_JOINT_NAMES) + 3
    if bpy.app.version >= (4, 4):
        assert action.is_action_layered and len(action.layers) == 1 and len(action.slots) == 1
        assert arm.animation_data.action_slot == action.slots[0]
    else:
        assert not hasattr(action, "slots") and len(action.fcurves) == len(curves)
    for fc in curves:
        assert fc.group is not None and fc.data_path.startswith(f'pose.bones["{fc.group.name}"].'), fc.data_path
        assert len(fc.keyframe_points) == len(result.people[0].frames)
    assert max_joint_error(clean_scene, result, built, 1) < 1e-4


def test_frame_offset_follows_the_strip(clean_scene, rng):
    result = random_result(rng, num_frames=10, num_people=1)
    built = build_take(bpy.context, result, BuildOptions(frame_offset=101))
    assert max_joint_error(clean_scene, result, built, 101) < 1e-4
    assert clean_scene.frame_start == result.source.frame_range[0] + 101
    assert clean_scene.frame_end == result.source.frame_range[1] + 100


@pytest.mark.parametrize("size, intrinsics", [
    ((1280, 720), (1000.0, 1000.0, 640.0, 360.0)),
    ((1280, 720), (900.0, 900.0, 600.3, 380.8)),     # off-centre principal point
    ((720, 1280), (1100.0, 1100.0, 350.0, 655.0)),   # portrait video
])
def test_projection_through_blender_camera(clean_scene, rng, size, intrinsics):
    result = random_result(rng, num_frames=12, num_people=1)
    result.source.width, result.source.height = size
    result.camera.intrinsics = np.array(intrinsics)
    built = build_take(bpy.context, result, BuildOptions())
    scene, cam = clean_scene, built.camera
    person = result.people[0]
    worst, checked = 0.0, 0
    for i, frame in enumerate(person.frames):
        scene.frame_set(int(frame) + 1)
        row = frame - result.source.frame_range[0]
        expected = project_points(person.joints_world[i], result.camera.R[row], result.camera.t[row], intrinsics)
        for j, point in enumerate(person.joints_world[i]):
            ndc = world_to_camera_view(scene, cam, Vector(point))
            if ndc.z < 0.3 or not (-0.5 < ndc.x < 1.5 and -0.5 < ndc.y < 1.5):
                continue  # behind, at the lens, or far outside the frame: not a pixel anyone sees
            u = ndc.x * size[0] - 0.5          # Blender's [0, W] plane -> OpenCV pixel centres
            v = (1.0 - ndc.y) * size[1] - 0.5
            worst = max(worst, abs(u - expected[j, 0]), abs(v - expected[j, 1]))
            checked += 1
    assert checked > 50 and worst < 0.5


def test_a_zoom_animates_the_lens_and_projects_through_it(clean_scene, rng):
    result = random_result(rng, num_frames=40, num_people=1)
    result.camera.intrinsics = np.array([1000.0, 1000.0, 640.0, 360.0])
    result.camera.focal_scale = np.linspace(1.0, 1.3, 40)
    built = build_take(bpy.context, result, BuildOptions())
    scene, cam, person = clean_scene, built.camera, result.people[0]
    base = 1000.0 * 36.0 / 1280                       # 1000 px across 1280 px on a 36 mm sensor
    checked = 0
    for i, frame in enumerate(person.frames):
        scene.frame_set(int(frame) + 1)
        row = frame - result.source.frame_range[0]
        assert cam.data.lens == pytest.approx(base * result.camera.focal_scale[row], rel=1e-5)
        K = result.camera.intrinsics_at([row])
        expected = project_points(person.joints_world[i][None], result.camera.R[row][None],
                                  result.camera.t[row][None], K)[0]
        for j, point in enumerate(person.joints_world[i]):
            ndc = world_to_camera_view(scene, cam, Vector(point))
            if ndc.z < 0.3 or not (0 < ndc.x < 1 and 0 < ndc.y < 1):
                continue
            assert ndc.x * 1280 - 0.5 == pytest.approx(expected[j, 0], abs=0.5)
            assert (1.0 - ndc.y) * 720 - 0.5 == pytest.approx(expected[j, 1], abs=0.5)
            checked += 1
    assert checked > 20
    build_take(bpy.context, result, BuildOptions())       # the take replaced: its lens action goes with it
    assert len([a for a in bpy.data.actions if a.name.endswith("_lens")]) == 1


def test_scene_settings_and_camera_keys(clean_scene, rng):
    result = random_result(rng, num_frames=15)
    built = build_take(bpy.context, result, BuildOptions())
    scene = clean_scene
    assert scene.render.fps == 30 and scene.render.fps_base == pytest.approx(1.001)
    assert (scene.render.resolution_x, scene.render.resolution_y) == (1280, 720)
    assert scene.camera == built.camera and scene.unit_settings.system == "METRIC"
    scene.frame_set(result.source.frame_range[0] + 1 + 7)
    np.testing.assert_allclose(np.array(built.camera.matrix_world.translation), result.camera.t[7], atol=1e-5)
    R_bl = np.array(built.camera.matrix_world.to_3x3())
    np.testing.assert_allclose(R_bl, result.camera.R[7] @ np.diag([1, -1, -1]), atol=1e-5)
    ground = bpy.data.objects["take_ground"]
    assert np.allclose([v.co.z for v in ground.data.vertices], 0)


def test_quaternion_keys_never_flip_hemisphere(clean_scene, rng):
    result = random_result(rng, num_frames=40, num_people=1)
    built = build_take(bpy.context, result, BuildOptions())
    curves = {(fc.data_path, fc.array_index): fc for fc in object_fcurves(built.armatures[0])}
    for name in SMPL_JOINT_NAMES:
        q = np.array([[kp.co[1] for kp in curves[(f'pose.bones["{name}"].rotation_quaternion', k)].keyframe_points]
                      for k in range(4)]).T
        assert np.all(np.sum(q[1:] * q[:-1], axis=1) > 0), name
    assert all(kp.interpolation == "LINEAR" for fc in curves.values() for kp in fc.keyframe_points)


def test_reimport_replaces_the_take(clean_scene, rng):
    result = random_result(rng, num_frames=10)
    build_take(bpy.context, result, BuildOptions())
    first = scene_snapshot()
    build_take(bpy.context, result, BuildOptions())
    assert scene_snapshot() == first
    assert len([o for o in bpy.data.objects if o.type == "ARMATURE"]) == 2


def test_failed_build_leaves_scene_and_previous_take_intact(clean_scene, rng, monkeypatch):
    result = random_result(rng, num_frames=10)
    build_take(bpy.context, result, BuildOptions())
    before = scene_snapshot()

    def broken_ground(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(build_module, "_build_ground", broken_ground)
    with pytest.raises(RuntimeError, match="disk full"):
        build_take(bpy.context, result, BuildOptions())
    assert scene_snapshot() == before


def test_save_and_reload_keeps_keys_fps_and_range(clean_scene, rng, tmp_path):
    result = random_result(rng, num_frames=20, num_people=1)
    built = build_take(bpy.context, result, BuildOptions())
    keys = {(fc.data_path, fc.array_index): [tuple(kp.co) for kp in fc.keyframe_points]
            for fc in object_fcurves(built.armatures[0])}
    name = built.armatures[0].name
    path = tmp_path / "shot.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.open_mainfile(filepath=str(path))
    scene = bpy.context.scene
    assert scene.render.fps == 30 and scene.render.fps_base == pytest.approx(1.001)
    assert (scene.frame_start, scene.frame_end) == (6, 25)
    again = {(fc.data_path, fc.array_index): [tuple(kp.co) for kp in fc.keyframe_points]
             for fc in object_fcurves(bpy.data.objects[name])}
    assert again == keys
    scene.frame_set(int(result.people[0].frames[3]) + 1)
    np.testing.assert_allclose(bone_heads_world(bpy.data.objects[name]), result.people[0].joints_world[3], atol=1e-4)


def _import_joints(arm, scene, frames, offset=1):
    out = []
    for f in frames:
        scene.frame_set(int(f) + offset)
        out.append(np.array([np.array(arm.matrix_world @ pb.head) for pb in
                             sorted(arm.pose.bones, key=lambda b: SMPL_JOINT_NAMES.index(b.name))]))
    return np.array(out)


def test_fbx_round_trip(clean_scene, rng, tmp_path):
    from tram_blender.scene.export import export_fbx

    result = random_result(rng, num_frames=12, num_people=1)
    # Blender's FBX importer rescales key times by fps_base for NTSC rates (29.97): use 30 fps here.
    result.source.fps = 30.0
    built = build_take(bpy.context, result, BuildOptions())
    path = export_fbx(bpy.context, built.armatures, built.camera, str(tmp_path / "take.fbx"))
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.import_scene.fbx(filepath=path, anim_offset=0.0, ignore_leaf_bones=False)
    arm = next(o for o in bpy.data.objects if o.type == "ARMATURE")
    got = _import_joints(arm, bpy.context.scene, result.people[0].frames)
    assert np.abs(got - result.people[0].joints_world).max() < 1e-3


def test_bvh_round_trip(clean_scene, rng, tmp_path):
    from tram_blender.scene.export import export_bvh

    result = random_result(rng, num_frames=12, num_people=1)
    result.source.fps = 30.0
    built = build_take(bpy.context, result, BuildOptions())
    path = export_bvh(bpy.context, built.armatures[0], str(tmp_path / "take.bvh"))
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.import_anim.bvh(filepath=path, rotate_mode="QUATERNION", use_fps_scale=False, axis_forward="Y",
                            axis_up="Z", update_scene_fps=True, update_scene_duration=True)
    arm = next(o for o in bpy.data.objects if o.type == "ARMATURE")
    start = bpy.context.scene.frame_start
    # the BVH importer keys frame 1 as the file's first frame
    got = _import_joints(arm, bpy.context.scene, result.people[0].frames - result.people[0].frames[0], offset=start)
    assert np.abs(got - result.people[0].joints_world).max() < 1e-3


def test_skinned_smpl_mesh_follows_linear_blend_skinning(clean_scene, rng, tmp_path):
    from helpers.synthetic import synthetic_smpl_arrays, write_smpl_pkl
    from tram_engine.body.smpl_model import load_smpl_model
    from tram_engine.skeleton import forward_kinematics

    arrays = synthetic_smpl_arrays(rng, num_vertices=60)
    pkl = write_smpl_pkl(tmp_path / "SMPL_NEUTRAL.pkl", arrays)
    model = load_smpl_model(pkl)
    result = random_result(rng, num_frames=5, num_people=1)
    person = result.people[0]
    person.rest_joints = model.rest_joints(person.betas.mean(0))
    person.joints_world, _ = forward_kinematics(person.rest_joints, person.rotations, person.transl_world)
    built = build_take(bpy.context, result, BuildOptions(smpl_model_path=str(pkl)))
    mesh_obj = built.meshes[0]
    i = 2
    bpy.context.scene.frame_set(int(person.frames[i]) + 1)
    depsgraph = bpy.context.evaluated_depsgraph_get()
    evaluated = mesh_obj.evaluated_get(depsgraph)
    got = np.array([np.array(evaluated.matrix_world @ v.co) for v in evaluated.to_mesh().vertices])
    # numpy LBS (no pose correctives) in the world
    v_rest = model.shaped_vertices(person.betas.mean(0))
    P, G = forward_kinematics(person.rest_joints, person.rotations[i], person.transl_world[i])
    J = person.rest_joints
    expected = np.einsum("vj,jvc->vc", model.weights,
                         np.einsum("jab,jvb->jva", G, v_rest[None] - J[:, None]) + P[:, None])
    np.testing.assert_allclose(got, expected, atol=1e-4)


def test_result_file_to_scene_through_disk(clean_scene, rng, tmp_path):
    result = random_result(rng, num_frames=8)
    back = load_result(save_result(result, tmp_path / "r.npz"))
    built = build_take(bpy.context, back, BuildOptions())
    assert max_joint_error(clean_scene, back, built, 1) < 1e-4


def test_contact_flags_travel_with_the_armature(clean_scene, rng):
    from tram_blender.scene.take_props import stored_contacts

    result = random_result(rng, num_frames=20, num_people=1)
    person = result.people[0]
    person.contacts = rng.uniform(size=person.contacts.shape) > 0.5
    built = build_take(bpy.context, result, BuildOptions(frame_offset=3))
    scene_frames = np.asarray(person.frames) + 3
    np.testing.assert_array_equal(stored_contacts(built.armatures[0], scene_frames), person.contacts)


def test_a_fisheye_takes_background_is_the_undistorted_video(clean_scene, rng, tmp_path):
    """The camera was fitted to the undistorted frames [start, end): those are its background, their
    first frame under the take's first frame. Without that copy, the source video."""
    import cv2

    def write(path, frames):
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 25.0, (64, 48))
        for _ in range(frames):
            writer.write(np.zeros((48, 64, 3), np.uint8))
        writer.release()
        return str(path)

    result = random_result(rng, num_frames=10, num_people=1)
    start = result.source.frame_range[0]
    result.source.video = write(tmp_path / "gopro.mp4", start + 10)
    result.extra["lens"] = {"model": "fisheye-equidistant", "focal_px": 300.0,
                            "undistorted_video": write(tmp_path / "shot.undistorted.mp4", 10),
                            "undistorted_first_frame": start}
    built = build_take(bpy.context, result, BuildOptions(frame_offset=1))
    (background,) = built.camera.data.background_images
    assert Path(background.clip.filepath).name == "shot.undistorted.mp4" and background.clip.frame_start == 1 + start
    Path(result.extra["lens"]["undistorted_video"]).unlink()
    assert build_module.background_video(result) == (result.source.video, 0)
