"""Export then re-import (Blender's own importers): joint world positions within 1 mm."""

import numpy as np
import pytest

import bpy
from helpers.blender_scene import pose_heads_world
from helpers.synthetic import random_result
from tram_blender.scene import export
from tram_blender.scene.build import BuildOptions, build_take
from tram_engine.skeleton import SMPL_JOINT_NAMES


def heads(obj, frames, names=SMPL_JOINT_NAMES):
    return pose_heads_world(obj, frames, names)


@pytest.fixture
def take(clean_scene, rng):
    result = random_result(rng, num_frames=12, num_people=1)
    result.source.fps = 30.0   # Blender's FBX import rescales key times of 29.97 fps files
    built = build_take(bpy.context, result, BuildOptions(frame_offset=1, background_video=False))
    arm = built.armatures[0]
    frames = result.people[0].frames + 1
    return arm, frames, heads(arm, frames)


def _reimported_armature():
    arms = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    assert len(arms) == 1
    return arms[0]


def _fresh_scene(fps=30):
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.context.scene.render.fps, bpy.context.scene.render.fps_base = fps, 1.0


@pytest.mark.parametrize("engine", ["unreal", "unity", "generic"])
def test_fbx_round_trip(take, tmp_path, engine):
    arm, frames, expected = take
    path = export.export_fbx(bpy.context, [arm], None, str(tmp_path / "take.fbx"), engine=engine)
    text = open(path, "rb").read()
    assert b"UnitScaleFactor" in text
    _fresh_scene()
    bpy.ops.import_scene.fbx(filepath=path, anim_offset=0.0,
                             bake_space_transform=export.FBX_ENGINES[engine]["bake_space_transform"])
    got = _reimported_armature()
    assert len(got.data.bones) == 24                   # no leaf bones added
    err = np.abs(heads(got, frames) - expected).max()
    print(f"FBX {engine}: max joint error {1000 * err:.4f} mm")
    assert err < 1e-3
    if engine != "generic":
        assert np.allclose(got.matrix_world.to_scale(), 1.0, atol=1e-6)   # the unit is declared, not scaled in
    if engine == "unity":
        assert np.allclose(got.matrix_world.to_euler(), 0.0, atol=1e-6)   # axis change baked in


def test_bvh_round_trip(take, tmp_path):
    arm, frames, expected = take
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = int(frames[0]), int(frames[-1])
    path = export.export_bvh(bpy.context, arm, str(tmp_path / "take.bvh"))
    _fresh_scene()
    bpy.ops.import_anim.bvh(filepath=path, rotate_mode="QUATERNION", use_fps_scale=False, axis_forward="Y",
                            axis_up="Z", frame_start=int(frames[0]))
    err = np.abs(heads(_reimported_armature(), frames) - expected).max()
    print(f"BVH: max joint error {1000 * err:.4f} mm")
    assert err < 1e-3


@pytest.mark.parametrize("suffix", [".glb", ".gltf"])
def test_gltf_round_trip(take, tmp_path, suffix):
    arm, frames, expected = take
    path = export.export_gltf(bpy.context, [arm], str(tmp_path / f"take{suffix}"))
    _fresh_scene()
    bpy.ops.import_scene.gltf(filepath=path)
    err = np.abs(heads(_reimported_armature(), frames) - expected).max()
    print(f"glTF {suffix}: max joint error {1000 * err:.4f} mm")
    assert err < 1e-3


def test_unknown_engine_is_refused(take, tmp_path):
    arm, _, _ = take
    with pytest.raises(ValueError, match="unknown FBX engine"):
        export.export_fbx(bpy.context, [arm], None, str(tmp_path / "x.fbx"), engine="godot")


def test_export_motion_operator_writes_the_active_character(take, tmp_path, rng):
    from helpers.rigs import MIXAMO_NAMES, a_pose_joints, build_rig
    from tram_blender.retarget import bake

    arm, frames, _ = take
    character = build_rig("Character", MIXAMO_NAMES, a_pose_joints(), rng)
    bake.retarget(bpy.context, arm, character)
    names = [b.name for b in character.pose.bones]
    expected = heads(character, frames, names)
    bpy.context.view_layer.objects.active = character
    path = tmp_path / "character.fbx"
    assert bpy.ops.tram.export_motion(filepath=str(path), format="UNREAL") == {"FINISHED"}
    _fresh_scene()
    bpy.ops.import_scene.fbx(filepath=str(path), anim_offset=0.0)
    got = _reimported_armature()
    assert got.name == "Character"
    err = np.abs(heads(got, frames, names) - expected).max()
    assert err < 1e-3
