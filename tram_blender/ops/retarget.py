"""Bone maps (detect, load/save JSON) and Retarget: bake a take onto the active armature."""

from __future__ import annotations

import bpy
from bpy.props import BoolProperty, StringProperty

from ..retarget import bake, maps
from ..scene.take_props import TAKE_PROP


def _active_armature(op, context):
    obj = context.active_object
    if obj is None or obj.type != "ARMATURE":
        op.report({"ERROR"}, "make the target armature the active object first")
        return None
    return obj


def take_armature(context, exclude=None):
    """The source for Retarget when none is named: the only take armature in the scene."""
    found = [o for o in context.scene.objects if o.type == "ARMATURE" and o.get(TAKE_PROP) and o != exclude]
    return found[0] if len(found) == 1 else None


class TRAM_OT_bone_map_detect(bpy.types.Operator):
    """Fill the active armature's bone map from the preset that matches its bone names"""

    bl_idname = "tram.bone_map_detect"
    bl_label = "Detect Bone Map"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        obj = _active_armature(self, context)
        if obj is None:
            return {"CANCELLED"}
        try:
            mapping, preset = bake.detect_map(obj)
        except maps.BoneMapError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        bake.store_map(obj, mapping, preset)
        self.report({"INFO"}, f"{obj.name}: {preset} bone names, {len(mapping)} of 24 SMPL joints mapped")
        return {"FINISHED"}


class _FileOp:
    filepath: StringProperty(subtype="FILE_PATH")
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}


class TRAM_OT_bone_map_save(_FileOp, bpy.types.Operator):
    """Save the active armature's bone map as JSON"""

    bl_idname = "tram.bone_map_save"
    bl_label = "Save Bone Map"

    def execute(self, context):
        obj = _active_armature(self, context)
        if obj is None:
            return {"CANCELLED"}
        try:
            maps.save_json(bpy.path.abspath(self.filepath), bake.stored_map(obj), obj.tram_bone_map_preset)
        except OSError as exc:
            self.report({"ERROR"}, f"{self.filepath}: cannot write: {exc.strerror or exc}")
            return {"CANCELLED"}
        return {"FINISHED"}


class TRAM_OT_bone_map_load(_FileOp, bpy.types.Operator):
    """Load a bone map from JSON onto the active armature"""

    bl_idname = "tram.bone_map_load"
    bl_label = "Load Bone Map"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        obj = _active_armature(self, context)
        if obj is None:
            return {"CANCELLED"}
        path = bpy.path.abspath(self.filepath)
        try:
            mapping, preset = maps.load_json(path)
            maps.check_map(mapping, [b.name for b in obj.data.bones], where=f"{path} on {obj.name}")
        except maps.BoneMapError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        bake.store_map(obj, mapping, preset)
        return {"FINISHED"}


class TRAM_OT_retarget(bpy.types.Operator):
    """Bake a TRAM take onto the active armature as a new action (the take is left untouched)"""

    bl_idname = "tram.retarget"
    bl_label = "Retarget Take"
    bl_options = {"REGISTER", "UNDO"}

    source: StringProperty(name="Source", description="The take armature to copy from (empty: the scene's only one)")
    in_place: BoolProperty(name="In Place", default=False,
                           description="Keep the root above the rig instead of moving through the world")

    def execute(self, context):
        target = _active_armature(self, context)
        if target is None:
            return {"CANCELLED"}
        source = bpy.data.objects.get(self.source) if self.source else take_armature(context, exclude=target)
        if source is None or source.type != "ARMATURE":
            self.report({"ERROR"}, f"no source armature {self.source!r}" if self.source
                        else "name the source take armature (the scene has none or several)")
            return {"CANCELLED"}
        try:
            action, scale = bake.retarget(context, source, target, in_place=self.in_place)
        except (maps.BoneMapError, ValueError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        blocked = bake.constrained_bones(target, bake.stored_map(target))
        if blocked:
            self.report({"WARNING"}, f"{target.name}: constraints on {', '.join(blocked[:4])}"
                                     f"{' ...' if len(blocked) > 4 else ''} override the baked keys; mute them or "
                                     "bake onto an unconstrained rig (for Rigify: the metarig)")
        self.report({"INFO"}, f"TRAM: baked {source.name} onto {target.name} as '{action.name}' "
                              f"(leg-length scale {scale:.3f})")
        return {"FINISHED"}


_classes = (TRAM_OT_bone_map_detect, TRAM_OT_bone_map_save, TRAM_OT_bone_map_load, TRAM_OT_retarget)


def register():
    bake.register()
    for cls in _classes:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(_classes):
        bpy.utils.unregister_class(cls)
    bake.unregister()
