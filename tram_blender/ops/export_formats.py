"""Export Motion: the active armature (a retargeted character) or the active take, for Unreal,
Unity (FBX), glTF or BVH; the armature's assigned action is the one take exported."""

from __future__ import annotations

import bpy
from bpy.props import EnumProperty, StringProperty

from ..scene.take_props import TAKE_PROP
from ..scene.export import bvh_paths, export_bvh, export_fbx, export_gltf
from .export_take import active_take, take_objects

FORMATS = [("UNREAL", "Unreal FBX", "FBX for Unreal Engine"), ("UNITY", "Unity FBX", "FBX for Unity"),
           ("GLTF", "glTF", "glTF binary (.glb)"), ("BVH", "BVH", "Motion capture")]
SUFFIX = {"UNREAL": ".fbx", "UNITY": ".fbx", "GLTF": ".glb", "BVH": ".bvh"}


def export_objects(context):
    """(armatures, camera): an active armature outside a take alone, else the active take's."""
    obj = context.active_object
    if obj is not None and obj.type == "ARMATURE" and not obj.get(TAKE_PROP):
        return [obj], None
    return take_objects(context, active_take(context))


def write(context, fmt: str, armatures, camera, path: str) -> list[str]:
    if fmt in ("UNREAL", "UNITY"):
        return [export_fbx(context, armatures, camera, path, engine=fmt.lower())]
    if fmt == "GLTF":
        return [export_gltf(context, armatures, path)]
    return [export_bvh(context, arm, p) for arm, p in zip(armatures, bvh_paths(path, armatures))]


class TRAM_OT_export_motion(bpy.types.Operator):
    """Export the active character or take for a game engine (FBX, glTF) or mocap tools (BVH)"""

    bl_idname = "tram.export_motion"
    bl_label = "Export Motion"

    filepath: StringProperty(subtype="FILE_PATH")
    format: EnumProperty(name="Format", items=FORMATS)

    def invoke(self, context, event):
        obj = context.active_object
        stem = active_take(context) or (obj.name if obj else "motion")
        self.filepath = bpy.path.abspath(f"//{stem}{SUFFIX[self.format]}")
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        armatures, camera = export_objects(context)
        if not armatures:
            self.report({"ERROR"}, "select an armature or an object of an imported TRAM take first")
            return {"CANCELLED"}
        written = write(context, self.format, armatures, camera if self.format != "GLTF" else None,
                        bpy.path.abspath(self.filepath))
        self.report({"INFO"}, "TRAM: wrote " + ", ".join(written))
        return {"FINISHED"}


register, unregister = bpy.utils.register_classes_factory((TRAM_OT_export_motion,))
