"""Add-on preferences: where the engine is and how it runs."""

from __future__ import annotations

import bpy
from bpy.props import EnumProperty, FloatProperty, StringProperty

from ..settings import ADDON_ID


class TRAM_AddonPreferences(bpy.types.AddonPreferences):
    bl_idname = ADDON_ID

    engine_python: StringProperty(
        name="Engine Python", subtype="FILE_PATH",
        description="Python executable of the environment where tram_engine is installed (e.g. .venv/bin/python)")
    models_dir: StringProperty(name="Models Folder", subtype="DIR_PATH",
                               description="Folder holding the model files (see `tram models`)")
    device: EnumProperty(name="Device", items=[("auto", "Auto", "GPU when available"), ("cpu", "CPU", ""),
                                               ("cuda", "CUDA", "NVIDIA GPU"), ("mps", "MPS", "Apple GPU")])
    backend: EnumProperty(name="Backend", items=[
        ("lite", "Lite", "Runs anywhere, no downloads (BlazePose, COLMAP)"),
        ("paper", "Paper", "TRAM's models (official checkpoints; GPU recommended)")])
    person_height: FloatProperty(name="Person Height", default=0.0, min=0.0, max=2.5, unit="LENGTH",
                                 description="Height of the filmed person in metres; 0 = estimate")
    smpl_model: StringProperty(name="SMPL Model File", subtype="FILE_PATH",
                               description="SMPL_NEUTRAL.pkl or .npz: adds a skinned body mesh on import")
    cache_dir: StringProperty(name="Cache Folder", subtype="DIR_PATH",
                              description="Where engine results and resumable stage caches go")

    def draw(self, context):
        layout = self.layout
        col = layout.column()
        col.prop(self, "engine_python")
        col.prop(self, "models_dir")
        row = col.row()
        row.prop(self, "device")
        row.prop(self, "backend")
        col.prop(self, "person_height")
        col.prop(self, "smpl_model")
        col.prop(self, "cache_dir")
        col.operator("tram.check_engine", icon="CHECKMARK")
        report = context.window_manager.tram_engine_report
        if not self.engine_python:
            col.label(text="Set Engine Python to the environment where tram_engine is installed.", icon="ERROR")
        for line in report.splitlines():
            col.label(text=line)


def register():
    bpy.utils.register_class(TRAM_AddonPreferences)


def unregister():
    bpy.utils.unregister_class(TRAM_AddonPreferences)
