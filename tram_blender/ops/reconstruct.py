"""Reconstruct Human: run the engine on the active strip or clip, then build the take.

Interactive: a modal operator polls the engine process on a 0.1 s timer, shows progress, and
Esc cancels (child ended, scene untouched). Background mode (`blender -b`, PyPI bpy): the same
operator runs synchronously, since modal handlers and timers never run there.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import bpy
from bpy.props import FloatProperty, StringProperty

from .._engine import contract, plausibility
from ..jobs import EngineJob, engine_command
from ..scene.build import BuildOptions, build_take
from ..settings import cache_dir, get_settings
from ..sources import VideoSource, active_video_source


@dataclass
class ReconstructRequest:
    source: VideoSource
    output: str
    command: list


def make_request(context, source: VideoSource, settings) -> ReconstructRequest:
    if not settings.engine_python:
        raise RuntimeError("no engine Python set: choose the Python that has tram_engine installed in the "
                           "TRAM add-on preferences (Engine Python)")
    if not os.path.isfile(source.path):
        raise RuntimeError(f"{source.path}: video file not found")
    stem = Path(source.path).stem
    out_dir = Path(cache_dir(settings)) / stem
    output = str(out_dir / f"{stem}_{source.first_frame}-{source.end_frame}.npz")
    args = ["reconstruct", source.path, "-o", output, "--progress", "json",
            "--start", str(source.first_frame), "--end", str(source.end_frame),
            "--backend", settings.backend, "--device", settings.device]
    if settings.models_dir:
        args += ["--models", settings.models_dir]
    if settings.person_height > 0:
        args += ["--height", f"{settings.person_height:.3f}"]
    args += ["--people", str(settings.people), "--max-people", str(settings.max_people)]
    if settings.lens:
        flag, value = settings.lens
        args += [flag, value if isinstance(value, str) else f"{value:g}"]
    if settings.capture_fps > 0:
        args += ["--capture-fps", f"{settings.capture_fps:g}"]
    return ReconstructRequest(source, output, engine_command(settings.engine_python, *args))


class ReconstructSession:
    """One engine run and its import; kept outside the operator so a file load can end it."""

    def __init__(self, request: ReconstructRequest):
        self.request = request
        self.job = EngineJob(request.command)
        self.built = None
        self.result = None
        self.error = ""

    def start(self):
        self.job.start()

    def tick(self, context) -> str:
        """'RUNNING', 'FINISHED' (take built) or 'FAILED' (self.error says why)."""
        running = self.job.poll()
        _show(context, self.job.state.fraction, self.job.state.status_text, running)
        if running:
            return "RUNNING"
        if self.job.cancelled:
            self.error = "cancelled"
            return "FAILED"
        if self.job.returncode != 0 or self.job.state.error:
            self.error = self.job.state.error or f"engine exited with code {self.job.returncode}"
            return "FAILED"
        path = self.job.state.result or self.request.output
        try:
            self.result = contract.load_result(path)
            self.built = build_take(context, self.result,
                                    BuildOptions(frame_offset=self.request.source.frame_offset,
                                                 smpl_model_path=get_settings(context).smpl_model))
        except contract.ResultFileError as exc:
            self.error = str(exc)
            return "FAILED"
        return "FINISHED"

    def cancel(self, context=None):
        self.job.cancel()
        if context is not None:
            _show(context, 0.0, "", False)


def _show(context, fraction, text, running):
    wm = context.window_manager
    wm.tram_progress = fraction
    wm.tram_status = text
    wm.tram_running = running
    workspace = getattr(context, "workspace", None)
    if workspace is not None and not bpy.app.background:
        workspace.status_text_set(text if running else None)
    for window in getattr(wm, "windows", []):
        for area in window.screen.areas:
            if area.type in {"VIEW_3D", "SEQUENCE_EDITOR", "CLIP_EDITOR"}:
                area.tag_redraw()


_active: list[ReconstructSession] = []


class TRAM_OT_reconstruct(bpy.types.Operator):
    """Reconstruct the person and the camera from the active movie strip or clip (Esc cancels)"""

    bl_idname = "tram.reconstruct"
    bl_label = "Reconstruct Human"
    bl_options = {"REGISTER"}

    video: StringProperty(name="Video", subtype="FILE_PATH",
                          description="Video to process instead of the active strip / clip")
    person_height: FloatProperty(name="Person Height", default=0.0, min=0.0, max=2.5, unit="LENGTH",
                                 description="The person's height in metres (0 = use the preferences)")

    _timer = None

    def _request(self, context) -> ReconstructRequest:
        settings = get_settings(context)
        if self.person_height > 0:
            settings.person_height = self.person_height
        settings.people, settings.max_people = people_choice(context.window_manager)
        settings.lens = lens_choice(context.window_manager)
        settings.capture_fps = float(getattr(context.window_manager, "tram_capture_fps", 0.0))
        if self.video:
            path = bpy.path.abspath(self.video)
            source = VideoSource(path, Path(path).stem, 0, 0, 1, 0.0)
        else:
            source = active_video_source(context)
            if source is None:
                raise RuntimeError("select a movie strip in the Sequencer or open a movie clip first")
        request = make_request(context, source, settings)
        if source.end_frame == 0:  # a plain file: let the engine take every frame
            i = request.command.index("--start")
            del request.command[i:i + 4]
        return request

    def _start_session(self, context):
        """A started session, or None after reporting why not."""
        if _active:
            self.report({"ERROR"}, "a TRAM reconstruction is already running")
            return None
        try:
            session = ReconstructSession(self._request(context))
        except RuntimeError as exc:
            self.report({"ERROR"}, str(exc))
            return None
        session.start()
        return session

    def execute(self, context):
        session = self._start_session(context)
        if session is None:
            return {"CANCELLED"}
        try:
            session.job.wait(on_update=lambda state: print(state.status_text, flush=True)
                             if bpy.app.background else None)
        except KeyboardInterrupt:
            session.cancel(context)  # the child has its own process group: end it too
            raise
        return self._finish(context, session, session.tick(context))

    def invoke(self, context, event):
        if bpy.app.background:
            return self.execute(context)
        session = self._start_session(context)
        if session is None:
            return {"CANCELLED"}
        _active.append(session)
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.1, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        session = _active[0] if _active else None
        if session is None:
            return self._stop(context, {"CANCELLED"})
        if event.type == "ESC":
            session.cancel(context)
            self.report({"WARNING"}, "TRAM: reconstruction cancelled; the scene is unchanged")
            return self._stop(context, {"CANCELLED"})
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        state = session.tick(context)
        if state == "RUNNING":
            return {"PASS_THROUGH"}
        return self._stop(context, self._finish(context, session, state))

    def _stop(self, context, outcome):
        if self._timer is not None:
            context.window_manager.event_timer_remove(self._timer)
            self._timer = None
        _active.clear()
        _show(context, 0.0, "", False)
        return outcome

    def _finish(self, context, session, state):
        for warning in session.job.state.warnings:
            self.report({"WARNING"}, warning)
        if state == "FINISHED":
            self.report({"INFO"}, f"TRAM: built take '{session.built.take}' with {len(session.built.armatures)} "
                                  "people")
            self._report_checks(session.result)
            return {"FINISHED"}
        self.report({"ERROR"}, f"TRAM: {session.error}")
        return {"CANCELLED"}


    def _report_checks(self, result):
        """The real-footage checks of the result: what an animator should look at before using it."""
        _, verdict = plausibility.evaluate(result)
        self.report({"INFO"} if verdict.ok else {"WARNING"}, f"TRAM checks: {verdict.summary()}")
        for finding in verdict.silent:
            self.report({"WARNING"}, f"TRAM: implausible {finding.check} ({finding.subject}): "
                                     f"{finding.value:.3g}, plausible {finding.bound}")


@bpy.app.handlers.persistent
def _cancel_on_load(*_args):
    for session in _active:
        session.cancel()
    _active.clear()


def people_choice(wm) -> tuple[str, int]:
    """The panel's People choice as the engine's --people and --max-people values."""
    choice = getattr(wm, "tram_people", "ALL")
    count = int(getattr(wm, "tram_people_count", 2))
    max_people = int(getattr(wm, "tram_max_people", 8))
    if choice == "MAIN":
        return "main", max_people
    if choice == "COUNT":
        return str(count), max(max_people, count)
    return "all", max_people


LENS_FLAGS = {"PIXELS": ("--focal", "tram_focal_px"), "FOV": ("--fov", "tram_fov_deg"),
              "MM": ("--lens", "tram_lens_mm")}


def lens_choice(wm) -> tuple:
    """The panel's Lens choice as the engine's option and value, or () to let the engine estimate it."""
    choice = getattr(wm, "tram_lens", "AUTO")
    if choice == "FISHEYE":
        return "--fisheye", "auto"      # the engine measures the fisheye's focal
    if choice not in LENS_FLAGS:
        return ()
    flag, prop = LENS_FLAGS[choice]
    return flag, float(getattr(wm, prop))


def register():
    wm = bpy.types.WindowManager
    wm.tram_lens = bpy.props.EnumProperty(name="Lens", default="AUTO", items=[
        ("AUTO", "Estimate", "The engine estimates the focal length from the footage"),
        ("PIXELS", "Pixels", "Focal length in pixels"),
        ("FOV", "Field of View", "Horizontal field of view"),
        ("MM", "35 mm Equiv.", "Focal length in mm, 35 mm equivalent (as phone specifications give it)"),
        ("FISHEYE", "Fisheye", "An action camera's fisheye: the engine undistorts the frames, measuring the lens "
                               "from the footage's straight edges")])
    wm.tram_focal_px = FloatProperty(name="Focal", default=1000.0, min=1.0, max=100000.0,
                                     description="Focal length in pixels of the video")
    wm.tram_fov_deg = FloatProperty(name="FOV", default=70.0, min=1.0, max=170.0,
                                    description="Horizontal field of view in degrees")
    wm.tram_lens_mm = FloatProperty(name="Focal", default=26.0, min=1.0, max=2000.0, unit="CAMERA",
                                    description="Focal length in mm, 35 mm equivalent")
    wm.tram_capture_fps = FloatProperty(name="Filmed At", default=0.0, min=0.0, max=10000.0,
                                        description="Frames per second the footage was filmed at, where it plays "
                                                    "slower (slow motion); 0 = the rate it plays at")
    wm.tram_people = bpy.props.EnumProperty(name="People", default="ALL", items=[
        ("ALL", "All", "Reconstruct every tracked person"),
        ("MAIN", "Main", "Only the most prominent person (size x time in view)"),
        ("COUNT", "Count", "The N most prominent people")])
    wm.tram_people_count = bpy.props.IntProperty(name="Count", default=2, min=1, max=32,
                                                 description="How many of the most prominent people")
    wm.tram_max_people = bpy.props.IntProperty(name="Max People", default=8, min=1, max=32,
                                               description="At most this many people (the most prominent)")
    wm.tram_progress = FloatProperty(name="TRAM Progress", min=0.0, max=1.0, subtype="FACTOR")
    wm.tram_status = StringProperty(name="TRAM Status")
    wm.tram_running = bpy.props.BoolProperty(name="TRAM Running")
    bpy.utils.register_class(TRAM_OT_reconstruct)
    bpy.app.handlers.load_pre.append(_cancel_on_load)


def unregister():
    if _cancel_on_load in bpy.app.handlers.load_pre:
        bpy.app.handlers.load_pre.remove(_cancel_on_load)
    _cancel_on_load()
    bpy.utils.unregister_class(TRAM_OT_reconstruct)
    wm = bpy.types.WindowManager
    for name in ("tram_progress", "tram_status", "tram_running", "tram_people", "tram_people_count",
                 "tram_max_people", "tram_lens", "tram_focal_px", "tram_fov_deg", "tram_lens_mm", "tram_capture_fps"):
        if hasattr(wm, name):
            delattr(wm, name)
