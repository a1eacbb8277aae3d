"""Import a result file or an official TRAM results folder into the scene."""

from __future__ import annotations

import os

import bpy
from bpy.props import BoolProperty, FloatProperty, IntProperty, StringProperty

from .._engine import contract, official, smpl_model
from ..scene.build import BuildOptions, build_take
from ..settings import get_settings


def _build_options(op, context) -> BuildOptions:
    settings = get_settings(context)
    return BuildOptions(frame_offset=op.frame_offset, ground=op.ground, background_video=op.background_video,
                        smpl_model_path=settings.smpl_model if op.smpl_mesh else "")


class _ImportProps:
    frame_offset: IntProperty(name="Start Frame", default=1,
                              description="Scene frame that shows the video's first frame")
    ground: BoolProperty(name="Ground Plane", default=True)
    background_video: BoolProperty(name="Video Background", default=True,
                                   description="Show the source video behind the camera view")
    smpl_mesh: BoolProperty(name="SMPL Mesh", default=True,
                            description="Add a skinned SMPL body when an SMPL model file is set in the preferences")


def report_built(op, built, result):
    for warning in list(result.warnings) + list(built.warnings):
        op.report({"WARNING"}, warning)
    op.report({"INFO"}, f"TRAM: imported take '{built.take}' ({len(built.armatures)} people, "
                        f"{result.source.num_frames} frames)")


class TRAM_OT_import_result(_ImportProps, bpy.types.Operator):
    """Import a TRAM result file (.npz): animated camera, one armature per person"""

    bl_idname = "tram.import_result"
    bl_label = "Import TRAM Result"
    bl_options = {"REGISTER", "UNDO"}

    filepath: StringProperty(subtype="FILE_PATH")
    filter_glob: StringProperty(default="*.npz", options={"HIDDEN"})

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        try:
            result = contract.load_result(bpy.path.abspath(self.filepath))
            built = build_take(context, result, _build_options(self, context))
        except contract.ResultFileError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        report_built(self, built, result)
        return {"FINISHED"}


class TRAM_OT_import_tram_folder(_ImportProps, bpy.types.Operator):
    """Import an official TRAM results folder (camera.npy and hps/)"""

    bl_idname = "tram.import_tram_folder"
    bl_label = "Import TRAM Folder"
    bl_options = {"REGISTER", "UNDO"}

    directory: StringProperty(subtype="DIR_PATH")
    video: StringProperty(name="Video", subtype="FILE_PATH",
                          description="The source video: gives the frame rate and shows behind the camera")
    fps: FloatProperty(name="FPS", default=0.0, min=0.0,
                       description="Frame rate when no video is given (TRAM does not store it); 0 = the video's")

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        folder = bpy.path.abspath(self.directory).rstrip("/\\") or self.directory
        video = bpy.path.abspath(self.video) if self.video else ""
        fps, size = self.fps or None, (None, None)
        clip = None
        if video:
            if not os.path.isfile(video):
                self.report({"ERROR"}, f"{video}: video file not found")
                return {"CANCELLED"}
            clip = bpy.data.movieclips.load(video)
            fps = fps or float(clip.fps)
            size = tuple(int(v) for v in clip.size)
            bpy.data.movieclips.remove(clip)  # the scene build loads its own copy
        settings = get_settings(context)
        try:
            smpl = smpl_model.load_smpl_model(settings.smpl_model) if settings.smpl_model else None
            result = official.import_official_folder(folder, fps, video=video or None, smpl_model=smpl,
                                                     width=size[0] or None, height=size[1] or None)
            built = build_take(context, result, _build_options(self, context))
        except (contract.ResultFileError, smpl_model.SmplModelError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        report_built(self, built, result)
        return {"FINISHED"}


register, unregister = bpy.utils.register_classes_factory((TRAM_OT_import_result, TRAM_OT_import_tram_folder))
