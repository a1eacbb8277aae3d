"""Retargeting a take onto rigs with other rest poses, bone axes and units, checked in Blender."""

import numpy as np
import pytest

import bpy
from helpers.rigs import MIXAMO_NAMES, UE4_NAMES, a_pose_joints, build_rig
from helpers.synthetic import random_result
from tram_blender.retarget import bake, maps, solve
from tram_blender.scene.actions import object_fcurves
from tram_blender.scene.build import BuildOptions, build_take


def heads_world(obj, names):
    mw = np.array(obj.matrix_world)
    return np.array([(mw @ np.r_[np.array(obj.pose.bones[n].head), 1.0])[:3] for n in names])


def limb_pairs(mapping):
    joints = [j for j in maps.JOINTS if j in mapping]
    return [(j, solve.limb_child(j, joints)) for j in joints if solve.limb_child(j, joints)]


def walk_result(rng, frames=30):
    result = random_result(rng, num_frames=frames, num_people=1)
    result.source.fps = 30.0
    return result


@pytest.fixture
def take(clean_scene, rng):
    result = walk_result(rng)
    built = build_take(bpy.context, result, BuildOptions(frame_offset=1, background_video=False))
    return result, built.armatures[0]


def test_mixamo_limbs_follow_the_take_within_two_degrees(take, rng):
    result, source = take
    target = build_rig("Character", MIXAMO_NAMES, a_pose_joints(), rng,
                       location=(2.0, -1.0, 0.0))
    action, scale = bake.retarget(bpy.context, source, target)
    assert target.tram_bone_map_preset == "Mixamo"
    assert target.animation_data.action == action and source.animation_data.action != action
    tgt_map = bake.stored_map(target)
    assert tgt_map["pelvis"] == "mixamorig:Hips" and len(tgt_map) == 24
    src_map = bake.bone_map(source)
    pairs = limb_pairs(tgt_map) + [("left_hip", "right_hip")]   # the last one checks the pelvis twist
    assert len(pairs) == 20
    worst = 0.0
    src_root, tgt_root = [], []
    for frame in result.people[0].frames + 1:
        bpy.context.scene.frame_set(int(frame))
        s = dict(zip(maps.JOINTS, heads_world(source, [src_map[j] for j in maps.JOINTS])))
        t = dict(zip(maps.JOINTS, heads_world(target, [tgt_map[j] for j in maps.JOINTS])))
        for joint, child in pairs:
            a, b = s[child] - s[joint], t[child] - t[joint]
            cos = a @ b / np.linalg.norm(a) / np.linalg.norm(b)
            worst = max(worst, np.degrees(np.arccos(np.clip(cos, -1, 1))))
        src_root.append(s["pelvis"])
        tgt_root.append(t["pelvis"])
    print(f"Mixamo A-pose rig: worst limb direction error {worst:.4f} deg over {len(pairs)} limbs x 30 frames")
    assert worst < 2.0, f"worst limb direction error {worst:.3f} deg"
    # Root: the source's motion scaled by the leg-length ratio, placed on the target's spot.
    src_root, tgt_root = np.array(src_root), np.array(tgt_root)
    assert 1.05 < scale < 1.3
    np.testing.assert_allclose(tgt_root - tgt_root[0], scale * (src_root - src_root[0]), atol=1e-4)
    np.testing.assert_allclose(tgt_root[:, 2], scale * src_root[:, 2], atol=1e-4)


def worst_limb_angle(source, target, frames):
    src_map, tgt_map = bake.bone_map(source), bake.bone_map(target)
    pairs = limb_pairs({j: b for j, b in tgt_map.items() if j in src_map})
    worst = 0.0
    for frame in frames:
        bpy.context.scene.frame_set(int(frame))
        s = dict(zip(tgt_map, heads_world(source, [src_map[j] for j in tgt_map])))
        t = dict(zip(tgt_map, heads_world(target, list(tgt_map.values()))))
        for joint, child in pairs:
            a, b = s[child] - s[joint], t[child] - t[joint]
            worst = max(worst, np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))
    return worst, len(pairs)


def test_rigify_metarig(take):
    import addon_utils

    result, source = take
    addon_utils.enable("rigify", default_set=True)
    try:
        bpy.ops.object.armature_human_metarig_add()
        metarig = bpy.context.active_object
        metarig.location = (-1.0, 0.5, 0.0)
        bpy.ops.tram.retarget(source=source.name)
        assert metarig.tram_bone_map_preset == "Rigify" and bake.stored_map(metarig)["left_hip"] == "thigh.L"
        worst, limbs = worst_limb_angle(source, metarig, result.people[0].frames + 1)
    finally:
        addon_utils.disable("rigify", default_set=True)
        for handlers in (bpy.app.handlers.load_post, bpy.app.handlers.depsgraph_update_post):
            for handler in [h for h in handlers if getattr(h, "__module__", "").startswith("rigify")]:
                handlers.remove(handler)     # disabling Rigify leaves these behind; they fail on later loads
    print(f"Rigify metarig: worst limb direction error {worst:.4f} deg over {limbs} limbs")
    assert limbs >= 15 and worst < 2.0


def test_unreal_mannequin_with_a_root_bone(take, rng):
    result, source = take
    target = build_rig("SK_Mannequin", UE4_NAMES, a_pose_joints(1.8, arm_drop_deg=0.0), rng, prefix="",
                       leaf_ends=False, centimetres=False, root_bone="root")
    action, _ = bake.retarget(bpy.context, source, target)
    assert target.tram_bone_map_preset == "UE4 Mannequin"
    worst, limbs = worst_limb_angle(source, target, result.people[0].frames + 1)
    print(f"UE4 Mannequin T-pose rig: worst limb direction error {worst:.4f} deg over {limbs} limbs")
    assert limbs == 19 and worst < 2.0
    paths = {fc.data_path for fc in object_fcurves(target)}
    assert 'pose.bones["pelvis"].location' in paths and not any('"root"' in p for p in paths)


def test_in_place_keeps_the_root_over_the_rig(take, rng):
    result, source = take
    target = build_rig("Character", MIXAMO_NAMES, a_pose_joints(), rng, location=(2.0, -1.0, 0))
    bake.retarget(bpy.context, source, target, in_place=True)
    roots = []
    for frame in result.people[0].frames[:10] + 1:
        bpy.context.scene.frame_set(int(frame))
        roots.append(heads_world(target, ["mixamorig:Hips"])[0])
    roots = np.array(roots)
    np.testing.assert_allclose(roots[:, :2], np.broadcast_to([2.0, -1.0], (10, 2)), atol=1e-4)
    assert np.ptp(roots[:, 2]) > 0.05     # the vertical motion stays


def test_source_keys_untouched_and_one_action_per_take(take, rng):
    _, source = take
    before = {fc.data_path + str(fc.array_index): np.array([k.co for k in fc.keyframe_points])
              for fc in object_fcurves(source)}
    target = build_rig("Character", MIXAMO_NAMES, a_pose_joints(), rng)
    own = bpy.data.actions.new("users_own_walk")      # the rig's own animation, no fake user
    target.animation_data_create().action = own
    first, _ = bake.retarget(bpy.context, source, target)
    assert own.use_fake_user
    second, _ = bake.retarget(bpy.context, source, target, name="take_b")
    after = {fc.data_path + str(fc.array_index): np.array([k.co for k in fc.keyframe_points])
             for fc in object_fcurves(source)}
    assert before.keys() == after.keys() and all(np.array_equal(before[k], after[k]) for k in before)
    assert first != second and target.animation_data.action == second
    assert first.name == f"take_{target.name}" and first.use_fake_user


def test_bone_map_saved_with_the_file_and_json(clean_scene, rng, tmp_path):
    build_rig("Character", MIXAMO_NAMES, a_pose_joints(), rng)
    bpy.ops.tram.bone_map_detect()
    obj = bpy.data.objects["Character"]
    items = {item.joint: item for item in obj.tram_bone_map}
    items["head"].bone = "mixamorig:HeadTop_End"     # user edits: another head bone, no hands
    items["left_hand"].bone = items["right_hand"].bone = ""
    path = tmp_path / "map.json"
    bpy.ops.tram.bone_map_save(filepath=str(path))
    blend = tmp_path / "rig.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    obj = bpy.data.objects["Character"]
    assert obj.tram_bone_map_preset == "Mixamo"
    stored = bake.stored_map(obj)
    assert stored["head"] == "mixamorig:HeadTop_End" and "left_hand" not in stored and len(stored) == 22
    mapping, preset = maps.load_json(path)
    assert mapping == stored and preset == "Mixamo"
    mapping["head"] = "mixamorig:Head"
    maps.save_json(path, mapping, "custom")
    bpy.context.view_layer.objects.active = obj
    bpy.ops.tram.bone_map_load(filepath=str(path))
    assert bake.stored_map(obj)["head"] == "mixamorig:Head" and obj.tram_bone_map_preset == "custom"
    path.write_text('{"bones": {"pelvis": "NoSuchBone"}}')
    with pytest.raises(RuntimeError, match="NoSuchBone"):
        bpy.ops.tram.bone_map_load(filepath=str(path))
    assert bake.stored_map(obj)["head"] == "mixamorig:Head"     # a bad file changes nothing


def test_retarget_operator(take, rng):
    _, source = take
    target = build_rig("Character", MIXAMO_NAMES, a_pose_joints(), rng)
    bpy.context.view_layer.objects.active = target
    assert bpy.ops.tram.retarget(source=source.name, in_place=False) == {"FINISHED"}
    assert target.animation_data.action.name == f"take_{target.name}"
    with pytest.raises(RuntimeError, match="same armature"):
        bpy.ops.tram.retarget(source=target.name)
    mapping = bake.stored_map(target)
    assert bake.constrained_bones(target, mapping) == []
    c = target.pose.bones["mixamorig:LeftArm"].constraints.new("COPY_ROTATION")
    assert bake.constrained_bones(target, mapping) == ["mixamorig:LeftArm"]
    c.mute = True
    assert bake.constrained_bones(target, mapping) == []


class _Layout:
    """Stands in for a UI layout (draw() never runs headless): records operator ids."""

    def __init__(self, calls):
        self.calls = calls

    def operator(self, idname, **kwargs):
        self.calls.append(idname)
        return type("Props", (), {})()

    def __getattr__(self, name):
        return lambda *args, **kwargs: self


def test_motion_panel_offers_registered_operators(take, rng):
    from tram_blender.ui.motion import draw_motion_panel

    target = build_rig("Character", MIXAMO_NAMES, a_pose_joints(), rng)
    bpy.context.view_layer.objects.active = target
    bpy.ops.tram.bone_map_detect()
    calls = []
    draw_motion_panel(_Layout(calls), bpy.context)
    assert {"tram.bone_map_detect", "tram.retarget", "tram.cleanup", "tram.export_motion"} <= set(calls)
    for idname in calls:
        group, name = idname.split(".")
        assert hasattr(bpy.types, f"{group.upper()}_OT_{name}"), idname     # registered, not just spelled
