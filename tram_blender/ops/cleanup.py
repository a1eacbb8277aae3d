"""Clean Up Motion: foot locking, jitter filter and floor snap, baked into a new action."""

from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty

from ..cleanup.bake import CleanupOptions, cleanup
from ..retarget import maps


class TRAM_OT_cleanup(bpy.types.Operator):
    """Lock feet in contact, smooth jitter and snap to the floor; the result is a new action"""

    bl_idname = "tram.cleanup"
    bl_label = "Clean Up Motion"
    bl_options = {"REGISTER", "UNDO"}

    foot_lock: BoolProperty(name="Foot Lock", default=True,
                            description="Pin feet while in contact (the take's contact flags, else estimated)")
    blend_frames: IntProperty(name="Blend Frames", default=4, min=0, max=30,
                              description="Frames to ease in and out of each foot lock")
    filter_strength: FloatProperty(name="Smoothing", default=0.0, min=0.0, max=1.0, subtype="FACTOR",
                                   description="Jitter filter strength (0 = off)")
    filter_method: EnumProperty(name="Filter", items=[
        ("butterworth", "Butterworth", "Zero-phase low-pass: no lag"),
        ("one_euro", "One-Euro", "Adaptive: smooths slow parts more than fast moves")])
    floor_snap: BoolProperty(name="Floor Snap", default=False,
                             description="Move the body so soles in contact touch the floor")
    floor: FloatProperty(name="Floor Height", default=0.0, unit="LENGTH")

    def execute(self, context):
        obj = context.active_object
        if obj is None or obj.type != "ARMATURE":
            self.report({"ERROR"}, "make the animated armature the active object first")
            return {"CANCELLED"}
        options = CleanupOptions(self.foot_lock, self.blend_frames, self.filter_strength, self.filter_method,
                                 self.floor_snap, self.floor)
        try:
            action, info = cleanup(context, obj, options)
        except (maps.BoneMapError, ValueError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        note = " (contacts estimated from the motion)" if info.get("contacts") == "estimated" else ""
        self.report({"INFO"}, f"TRAM: cleaned motion in '{action.name}'{note}")
        return {"FINISHED"}


register, unregister = bpy.utils.register_classes_factory((TRAM_OT_cleanup,))
