"""The TRAM tab's Motion panel: bone map, retargeting, clean-up and engine exports."""

from __future__ import annotations

import bpy


class TRAM_UL_bone_map(bpy.types.UIList):
    """SMPL joint -> the rig's bone, editable (a search over the armature's bones)."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index=0):
        row = layout.row(align=True)
        row.label(text=item.joint)
        if data.type == "ARMATURE":
            row.prop_search(item, "bone", data.data, "bones", text="")
        else:
            row.prop(item, "bone", text="")


def draw_motion_panel(layout, context) -> None:
    obj = context.active_object
    box = layout.box()
    box.label(text="Retarget", icon="ARMATURE_DATA")
    if obj is not None and obj.type == "ARMATURE":
        box.label(text=f"{obj.name}: {obj.tram_bone_map_preset or 'no bone map yet'}")
        row = box.row(align=True)
        row.operator("tram.bone_map_detect", text="Detect")
        row.operator("tram.bone_map_load", text="Load", icon="IMPORT")
        row.operator("tram.bone_map_save", text="Save", icon="EXPORT")
        if len(obj.tram_bone_map):
            box.template_list("TRAM_UL_bone_map", "", obj, "tram_bone_map", obj, "tram_bone_map_index", rows=6)
        row = box.row(align=True)
        row.operator("tram.retarget", text="Bake Take onto Rig").in_place = False
        row.operator("tram.retarget", text="In Place").in_place = True
    else:
        box.label(text="Select the character's armature", icon="INFO")
    layout.operator("tram.cleanup", icon="MOD_SMOOTH")
    row = layout.row(align=True)
    for fmt, text in (("UNREAL", "Unreal"), ("UNITY", "Unity"), ("GLTF", "glTF"), ("BVH", "BVH")):
        row.operator("tram.export_motion", text=text).format = fmt


class TRAM_PT_motion(bpy.types.Panel):
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "TRAM"
    bl_label = "Motion"
    bl_idname = "TRAM_PT_motion"
    bl_parent_id = "TRAM_PT_view3d"

    def draw(self, context):
        draw_motion_panel(self.layout, context)


register, unregister = bpy.utils.register_classes_factory((TRAM_UL_bone_map, TRAM_PT_motion))
