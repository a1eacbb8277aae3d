"""Export the take of the active object as FBX or BVH."""

from __future__ import annotations

import bpy
from bpy.props import EnumProperty, StringProperty

from ..scene.take_props import TAKE_PROP
from ..scene.export import bvh_paths, export_bvh, export_fbx


def take_objects(context, take: str):
    collection = next((c for c in bpy.data.collections if c.get(TAKE_PROP) == take), None)
    if collection is None:
        return [], None
    armatures = [o for o in collection.all_objects if o.type == "ARMATURE"]
    camera = next((o for o in collection.all_objects if o.type == "CAMERA"), None)
    return armatures, camera


def active_take(context) -> str:
    obj = context.active_object
    if obj is not None:
        if obj.get(TAKE_PROP):
            return obj[TAKE_PROP]
        for collection in obj.users_collection:
            if collection.get(TAKE_PROP):
                return collection[TAKE_PROP]
    takes = [c[TAKE_PROP] for c in bpy.data.collections if c.get(TAKE_PROP)]
    return takes[0] if len(takes) == 1 else ""


class TRAM_OT_export(bpy.types.Operator):
    """Export the active take's animation for game engines (FBX) or mocap tools (BVH)"""

    bl_idname = "tram.export"
    bl_label = "Export TRAM Take"

    filepath: StringProperty(subtype="FILE_PATH")
    format: EnumProperty(name="Format", items=[("FBX", "FBX", "Unreal / Unity"), ("BVH", "BVH", "Motion capture")])

    def invoke(self, context, event):
        take = active_take(context) or "take"
        self.filepath = bpy.path.abspath(f"//{take}.{self.format.lower()}")
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        take = active_take(context)
        armatures, camera = take_objects(context, take)
        if not armatures:
            self.report({"ERROR"}, "select an object of an imported TRAM take first")
            return {"CANCELLED"}
        path = bpy.path.abspath(self.filepath)
        if self.format == "FBX":
            written = [export_fbx(context, armatures, camera, path)]
        else:
            written = [export_bvh(context, arm, p) for arm, p in zip(armatures, bvh_paths(path, armatures))]
        self.report({"INFO"}, "TRAM: wrote " + ", ".join(written))
        return {"FINISHED"}


def register():
    bpy.utils.register_class(TRAM_OT_export)


def unregister():
    bpy.utils.unregister_class(TRAM_OT_export)
