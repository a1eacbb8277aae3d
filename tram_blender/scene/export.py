"""FBX (generic, Unreal, Unity), BVH and glTF export of a take's armatures (data API selection,
works headless). Every format carries the armature's assigned action as the one take."""

from __future__ import annotations

from pathlib import Path

import bpy


def _select_only(context, objects, active):
    for obj in context.view_layer.objects:
        obj.select_set(obj in objects)
    context.view_layer.objects.active = active


# Per engine: both read FBX's declared unit (FBX_SCALE_UNITS: objects keep scale 1 and the file
# says 1 unit = 1 m, so Unreal's centimetres and Unity's metres both come out right) and its
# declared axes (-Z forward, Y up). Unity also gets the axis change baked into the data (Blender's
# "Apply Transform"), so objects arrive without a -90 degree X rotation on the root.
FBX_ENGINES = {
    "generic": {"apply_scale_options": "FBX_SCALE_NONE", "bake_space_transform": False},
    "unreal": {"apply_scale_options": "FBX_SCALE_UNITS", "bake_space_transform": False},
    "unity": {"apply_scale_options": "FBX_SCALE_UNITS", "bake_space_transform": True},
}


def export_fbx(context, armatures, camera, filepath: str, engine: str = "generic") -> str:
    """Game-engine FBX: no leaf bones, lossless bake (every frame keyed, no simplification),
    one take per action; engine in FBX_ENGINES sets unit and axis handling."""
    if engine not in FBX_ENGINES:
        raise ValueError(f"unknown FBX engine preset {engine!r}; use one of {', '.join(FBX_ENGINES)}")
    objects = list(armatures) + ([camera] if camera is not None else [])
    _select_only(context, objects, armatures[0] if armatures else camera)
    Path(filepath).parent.mkdir(parents=True, exist_ok=True)
    bpy.ops.export_scene.fbx(
        filepath=str(filepath), use_selection=True, object_types={"ARMATURE", "CAMERA", "MESH"},
        add_leaf_bones=False, bake_anim=True, bake_anim_use_all_actions=False, bake_anim_use_nla_strips=False,
        bake_anim_simplify_factor=0.0, bake_anim_step=1.0, bake_anim_force_startend_keying=True,
        apply_unit_scale=True, axis_forward="-Z", axis_up="Y", primary_bone_axis="Y", secondary_bone_axis="X",
        **FBX_ENGINES[engine])
    return str(filepath)


def export_gltf(context, armatures, filepath: str) -> str:
    """glTF binary (.glb) or JSON (.gltf) by suffix; every frame sampled, the active actions only."""
    _select_only(context, list(armatures), armatures[0])
    Path(filepath).parent.mkdir(parents=True, exist_ok=True)
    fmt = "GLTF_SEPARATE" if str(filepath).lower().endswith(".gltf") else "GLB"
    bpy.ops.export_scene.gltf(
        filepath=str(filepath), export_format=fmt, use_selection=True, export_animations=True,
        export_animation_mode="ACTIVE_ACTIONS", export_force_sampling=True, export_frame_step=1,
        export_optimize_animation_size=False, export_def_bones=False, export_yup=True)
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
