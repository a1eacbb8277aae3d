"""The TRAM sidebar tab in the 3D Viewport, the Sequencer and the Clip Editor."""

from __future__ import annotations

import bpy

from ..ops.reconstruct import LENS_FLAGS
from ..sources import active_video_source


def draw_tram_panel(layout, context) -> None:
    wm = context.window_manager
    source = active_video_source(context)
    box = layout.box()
    if source is not None:
        box.label(text=f"{source.name}: frames {source.first_frame}-{max(source.end_frame - 1, source.first_frame)}",
                  icon="FILE_MOVIE")
    else:
        box.label(text="Select a movie strip or clip", icon="INFO")
    if wm.tram_running:
        layout.progress(factor=wm.tram_progress, type="BAR", text=wm.tram_status or "Working...")
        layout.label(text="Esc cancels", icon="CANCEL")
    else:
        row = layout.row()
        row.scale_y = 1.4
        row.enabled = source is not None
        row.operator("tram.reconstruct", icon="ARMATURE_DATA")
        row = layout.row(align=True)
        row.prop(wm, "tram_people", expand=True)
        if wm.tram_people == "COUNT":
            row.prop(wm, "tram_people_count", text="")
        if wm.tram_people != "MAIN":
            layout.prop(wm, "tram_max_people")
        row = layout.row(align=True)
        row.prop(wm, "tram_lens", text="Lens")
        if wm.tram_lens in LENS_FLAGS:
            row.prop(wm, LENS_FLAGS[wm.tram_lens][1], text="")
        layout.prop(wm, "tram_capture_fps")
    col = layout.column(align=True)
    col.operator("tram.import_result", icon="IMPORT")
    col.operator("tram.import_tram_folder", icon="FILE_FOLDER")
    row = layout.row(align=True)
    row.operator("tram.export", text="FBX").format = "FBX"
    row.operator("tram.export", text="BVH").format = "BVH"


class _TramPanel:
    bl_region_type = "UI"
    bl_category = "TRAM"
    bl_label = "TRAM"

    def draw(self, context):
        draw_tram_panel(self.layout, context)


class TRAM_PT_view3d(_TramPanel, bpy.types.Panel):
    bl_space_type = "VIEW_3D"
    bl_idname = "TRAM_PT_view3d"


class TRAM_PT_sequencer(_TramPanel, bpy.types.Panel):
    bl_space_type = "SEQUENCE_EDITOR"
    bl_idname = "TRAM_PT_sequencer"


class TRAM_PT_clip(_TramPanel, bpy.types.Panel):
    bl_space_type = "CLIP_EDITOR"
    bl_idname = "TRAM_PT_clip"


register, unregister = bpy.utils.register_classes_factory((TRAM_PT_view3d, TRAM_PT_sequencer, TRAM_PT_clip))
