"""FBX and BVH export of a take's armatures (data API selection, works headless)."""

from __future__ import annotations

from pathlib import Path

import bpy


def _select_only(context, objects, active):
    for obj in context.view_layer.objects:
        obj.select_set(obj in objects)
    context.view_layer.objects.active = active


def export_fbx(context, armatures, camera, filepath: str) -> str:
    """Game-engine friendly FBX: no leaf bones, lossless bake, metres, one take per action."""
    objects = list(armatures) + ([camera] if camera is not None else [])
    _select_only(context, objects, armatures[0] if armatures else camera)
    Path(filepath).parent.mkdir(parents=True, exist_ok=True)
    bpy.ops.export_scene.fbx(
        filepath=str(filepath), use_selection=True, object_types={"ARMATURE", "CAMERA", "MESH"},
        add_leaf_bones=False, bake_anim=True, bake_anim_use_all_actions=False, bake_anim_use_nla_strips=False,
        bake_anim_simplify_factor=0.0, bake_anim_force_startend_keying=True, apply_unit_scale=True,
        axis_forward="-Z", axis_up="Y")
    return str(filepath)


def export_bvh(context, armature, filepath: str) -> str:
    _select_only(context, [armature], armature)
    Path(filepath).parent.mkdir(parents=True, exist_ok=True)
    scene = context.scene
    bpy.ops.export_anim.bvh(filepath=str(filepath), frame_start=scene.frame_start, frame_end=scene.frame_end,
                            rotate_mode="NATIVE", root_transform_only=False, global_scale=1.0)
    return str(filepath)


def bvh_paths(filepath: str, armatures) -> list[str]:
    """One BVH per armature: the path itself for one person, name-suffixed for several."""
    if len(armatures) <= 1:
        return [filepath]
    p = Path(filepath)
    return [str(p.with_name(f"{p.stem}_{arm.name}{p.suffix or '.bvh'}")) for arm in armatures]
