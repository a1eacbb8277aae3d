"""Operators, headless: import, corrupt input, reconstruct through a child process, cancel."""

import json
import os
import stat
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import bpy
from helpers.blender_scene import editor_strips, scene_snapshot
from helpers.synthetic import random_result, write_official_folder
from tram_blender.jobs import EngineJob
from tram_blender.ops.reconstruct import ReconstructSession, make_request
from tram_blender.settings import Settings
from tram_blender.sources import VideoSource, active_video_source, strip_content_range
from tram_engine.contract import save_result

HELPERS = Path(__file__).resolve().parents[1] / "helpers"


@pytest.fixture
def result_file(tmp_path, rng):
    return save_result(random_result(rng, num_frames=15), tmp_path / "take.npz")


@pytest.fixture
def stand_in(tmp_path, monkeypatch, result_file):
    """An executable that plays the engine's part of the protocol."""
    exe = tmp_path / "engine-python"
    exe.write_text(f"#!{sys.executable}\nimport runpy, sys\nsys.argv = [{str(HELPERS / 'stand_in_engine.py')!r}]"
                   " + sys.argv[1:]\nrunpy.run_path(sys.argv[0], run_name='__main__')\n")
    exe.chmod(exe.stat().st_mode | stat.S_IEXEC)
    monkeypatch.setenv("TRAM_STAND_IN_RESULT", str(result_file))
    monkeypatch.setenv("TRAM_STAND_IN_PID", str(tmp_path / "pid"))
    monkeypatch.setenv("TRAM_STAND_IN_ARGS", str(tmp_path / "args.json"))
    monkeypatch.setenv("TRAM_ENGINE_PYTHON", str(exe))
    monkeypatch.setenv("TRAM_CACHE_DIR", str(tmp_path / "cache"))
    return exe


def test_import_operator_twice_gives_one_take(clean_scene, result_file):
    assert bpy.ops.tram.import_result(filepath=str(result_file)) == {"FINISHED"}
    first = scene_snapshot()
    assert bpy.ops.tram.import_result(filepath=str(result_file)) == {"FINISHED"}
    assert scene_snapshot() == first
    assert len([o for o in bpy.data.objects if o.type == "ARMATURE"]) == 2


def test_corrupt_result_reports_error_and_adds_nothing(clean_scene, tmp_path, result_file):
    bpy.ops.tram.import_result(filepath=str(result_file))
    before = scene_snapshot()
    bad = tmp_path / "bad.npz"
    bad.write_bytes(result_file.read_bytes()[:5000])
    with pytest.raises(RuntimeError, match="bad.npz: not a readable result file"):
        bpy.ops.tram.import_result(filepath=str(bad))
    assert scene_snapshot() == before


def test_import_official_folder_operator(clean_scene, tmp_path, rng):
    folder = tmp_path / "results" / "dance"
    write_official_folder(folder, rng)
    assert bpy.ops.tram.import_tram_folder(directory=str(folder), fps=24.0) == {"FINISHED"}
    assert bpy.context.scene.render.fps == 24
    assert {o.name for o in bpy.data.objects} >= {"dance_camera", "dance_person_0", "dance_person_2"}
    with pytest.raises(RuntimeError, match="frame rate unknown"):
        bpy.ops.tram.import_tram_folder(directory=str(folder), fps=0.0)


def test_reconstruct_in_background_runs_the_engine_and_builds(clean_scene, stand_in, tmp_path):
    video = tmp_path / "clip.mp4"
    video.write_bytes(b"not decoded by the stand-in")
    assert bpy.ops.tram.reconstruct(video=str(video)) == {"FINISHED"}
    args = json.loads((tmp_path / "args.json").read_text())
    assert args[:3] == ["-m", "tram_engine", "reconstruct"] and "--progress" in args
    assert len([o for o in bpy.data.objects if o.type == "ARMATURE"]) == 2


def test_reconstruct_engine_error_is_reported(clean_scene, stand_in, tmp_path, monkeypatch):
    monkeypatch.setenv("TRAM_STAND_IN_MODE", "fail")
    video = tmp_path / "clip.mp4"
    video.write_bytes(b"x")
    before = scene_snapshot()
    with pytest.raises(RuntimeError, match="no person found"):
        bpy.ops.tram.reconstruct(video=str(video))
    assert scene_snapshot() == before


def test_reconstruct_without_engine_python_says_what_to_do(clean_scene, tmp_path, monkeypatch):
    monkeypatch.delenv("TRAM_ENGINE_PYTHON", raising=False)
    video = tmp_path / "clip.mp4"
    video.write_bytes(b"x")
    with pytest.raises(RuntimeError, match="Engine Python"):
        bpy.ops.tram.reconstruct(video=str(video))


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie still answers kill(0); check its state
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except FileNotFoundError:
        return False


def test_cancel_ends_the_child_and_leaves_scene_unchanged(clean_scene, stand_in, tmp_path, monkeypatch,
                                                          result_file):
    bpy.ops.tram.import_result(filepath=str(result_file))
    before = scene_snapshot()
    monkeypatch.setenv("TRAM_STAND_IN_MODE", "slow")
    video = tmp_path / "clip.mp4"
    video.write_bytes(b"x")
    source = VideoSource(str(video), "clip", 0, 100, 1, 30.0)
    settings = Settings(engine_python=str(stand_in), cache_dir=str(tmp_path / "cache"))
    session = ReconstructSession(make_request(bpy.context, source, settings))
    session.start()
    deadline = time.time() + 600      # stops a hang only: the loop ends at the third message
    while session.job.state.done < 3 and time.time() < deadline:
        assert session.tick(bpy.context) == "RUNNING"
        time.sleep(0.05)
    assert session.job.state.stage == "people"
    assert bpy.context.window_manager.tram_running
    pid = int((tmp_path / "pid").read_text())
    session.cancel(bpy.context)
    assert not _alive(pid)
    assert session.tick(bpy.context) == "FAILED" and session.error == "cancelled"
    assert scene_snapshot() == before
    assert not bpy.context.window_manager.tram_running


def test_engine_job_reports_a_missing_python():
    job = EngineJob(["/nonexistent/python", "-m", "tram_engine"])
    job.start()
    assert not job.poll() and "cannot start the engine" in job.state.error


def test_strip_range_arithmetic():
    assert strip_content_range(1, 11, 51, 100) == (10, 50)       # trimmed 10 frames at each side
    assert strip_content_range(101, 101, 201, 100) == (0, 100)    # moved, untrimmed
    assert strip_content_range(1, -5, 500, 100) == (0, 100)       # handles beyond the content


def _write_video(path: Path, frames=30, size=(160, 96), fps=25.0):
    import cv2

    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
    for i in range(frames):
        img = np.full((size[1], size[0], 3), (i * 8) % 255, np.uint8)
        writer.write(img)
    writer.release()
    return path


def test_active_strip_source_honours_trim(clean_scene, tmp_path):
    video = _write_video(tmp_path / "walk.mp4")
    editor = clean_scene.sequence_editor_create()
    strip = editor_strips(editor).new_movie(name="walk", filepath=str(video), channel=1, frame_start=50)
    strip.frame_offset_start = 5
    strip.frame_offset_end = 7
    editor.active_strip = strip
    source = active_video_source(bpy.context)
    assert source.path == str(video) and source.fps == pytest.approx(25.0)
    assert (source.first_frame, source.end_frame, source.frame_offset) == (5, 23, 50)


def test_active_clip_source(clean_scene, tmp_path):
    video = _write_video(tmp_path / "run.mp4", frames=12)
    clip = bpy.data.movieclips.load(str(video))
    clean_scene.active_clip = clip
    source = active_video_source(bpy.context)
    assert (source.first_frame, source.end_frame) == (0, 12) and source.name == "run.mp4"


def test_reconstruct_request_uses_the_strip_range(clean_scene, tmp_path):
    video = _write_video(tmp_path / "walk.mp4")
    source = VideoSource(str(video), "walk", 5, 23, 50, 25.0)
    request = make_request(bpy.context, source, Settings(engine_python="/usr/bin/python3", person_height=1.8,
                                                         cache_dir=str(tmp_path)))
    cmd = request.command
    assert cmd[cmd.index("--start") + 1] == "5" and cmd[cmd.index("--end") + 1] == "23"
    assert cmd[cmd.index("--height") + 1] == "1.800"
    assert request.output.endswith("walk_5-23.npz")


def test_reconstruct_human_with_the_real_engine(clean_scene, engine_cache, monkeypatch):
    """The sidebar button's path end to end: strip -> engine child process (lite pipeline) -> take. The
    first Blender line of a run computes the take, the others resume from its stage caches (engine_cache)."""
    from conftest import shared_data

    video = shared_data("videos_people", "gvhmr_tennis.mp4")
    monkeypatch.setenv("TRAM_ENGINE_PYTHON", sys.executable)
    monkeypatch.setenv("TRAM_CACHE_DIR", str(engine_cache))
    editor = clean_scene.sequence_editor_create()
    strip = editor_strips(editor).new_movie(name="tennis", filepath=str(video), channel=1, frame_start=1)
    strip.frame_offset_start = 100   # the user trimmed the strip: frames 100..179 only
    strip.frame_offset_end = strip.frame_duration - 180
    editor.active_strip = strip
    assert bpy.ops.tram.reconstruct() == {"FINISHED"}
    arm = next(o for o in bpy.data.objects if o.type == "ARMATURE")
    assert (clean_scene.frame_start, clean_scene.frame_end) == (101, 180)   # follows the strip
    assert clean_scene.render.fps == 30 and clean_scene.render.fps_base == pytest.approx(30 / 29.83, abs=1e-3)
    clean_scene.frame_set(140)
    assert arm.pose.bones["pelvis"].head.length > 0


def test_reconstruct_reports_the_real_footage_checks(clean_scene, stand_in, tmp_path, capfd):
    video = tmp_path / "clip.mp4"
    video.write_bytes(b"not decoded by the stand-in")
    assert bpy.ops.tram.reconstruct(video=str(video)) == {"FINISHED"}
    out = capfd.readouterr()
    text = out.out + out.err
    assert "TRAM checks: FAIL" in text      # the stand-in's random take is no plausible person
    assert "TRAM: implausible root_speed (p0)" in text


def test_reconstruct_request_passes_the_people_choice(clean_scene, tmp_path):
    from tram_blender.ops.reconstruct import people_choice

    video = _write_video(tmp_path / "walk.mp4")
    source = VideoSource(str(video), "walk", 0, 10, 50, 25.0)
    wm = bpy.context.window_manager
    assert people_choice(wm) == ("all", 8)
    wm.tram_people, wm.tram_people_count, wm.tram_max_people = "COUNT", 3, 2
    people, max_people = people_choice(wm)
    assert (people, max_people) == ("3", 3)
    request = make_request(bpy.context, source, Settings(engine_python="/usr/bin/python3", cache_dir=str(tmp_path),
                                                         people=people, max_people=max_people))
    cmd = request.command
    assert cmd[cmd.index("--people") + 1] == "3" and cmd[cmd.index("--max-people") + 1] == "3"
    wm.tram_people = "MAIN"
    assert people_choice(wm) == ("main", 2)
    wm.tram_people = "ALL"


def test_reconstruct_request_passes_the_lens_choice(clean_scene, tmp_path):
    from tram_blender.ops.reconstruct import lens_choice

    video = _write_video(tmp_path / "walk.mp4")
    source = VideoSource(str(video), "walk", 0, 10, 50, 25.0)
    wm = bpy.context.window_manager
    assert lens_choice(wm) == ()
    command = make_request(bpy.context, source, Settings(engine_python="/usr/bin/python3",
                                                         cache_dir=str(tmp_path))).command
    assert not {"--focal", "--fov", "--lens"} & set(command)
    wm.tram_lens, wm.tram_fov_deg = "FOV", 64.5
    settings = Settings(engine_python="/usr/bin/python3", cache_dir=str(tmp_path), lens=lens_choice(wm))
    command = make_request(bpy.context, source, settings).command
    assert command[command.index("--fov") + 1] == "64.5"
    wm.tram_lens, wm.tram_lens_mm = "MM", 26.0
    assert lens_choice(wm) == ("--lens", 26.0)
    wm.tram_lens, wm.tram_focal_px = "PIXELS", 1962.0
    assert lens_choice(wm) == ("--focal", 1962.0)
    wm.tram_lens = "FISHEYE"
    settings = Settings(engine_python="/usr/bin/python3", cache_dir=str(tmp_path), lens=lens_choice(wm))
    command = make_request(bpy.context, source, settings).command
    assert command[command.index("--fisheye") + 1] == "auto"
    wm.tram_lens = "AUTO"
    assert "--capture-fps" not in command
    settings = Settings(engine_python="/usr/bin/python3", cache_dir=str(tmp_path), capture_fps=119.88)
    command = make_request(bpy.context, source, settings).command
    assert command[command.index("--capture-fps") + 1] == "119.88"


class _PropLayout:
    """Stands in for a UI layout (draw() never runs headless): records the properties drawn."""

    def __init__(self, drawn):
        self.drawn = drawn

    def prop(self, owner, name, **kwargs):
        assert hasattr(owner, name), name        # a real property, not just spelled
        self.drawn.append(name)

    def __getattr__(self, name):
        return lambda *args, **kwargs: self


def test_panel_draws_the_lens_value_of_the_chosen_kind(clean_scene):
    from tram_blender.ui.panels import draw_tram_panel

    wm = bpy.context.window_manager
    for choice, field in (("AUTO", None), ("PIXELS", "tram_focal_px"), ("FOV", "tram_fov_deg"), ("MM", "tram_lens_mm"),
                          ("FISHEYE", None)):
        wm.tram_lens = choice
        drawn = []
        draw_tram_panel(_PropLayout(drawn), bpy.context)
        values = {"tram_focal_px", "tram_fov_deg", "tram_lens_mm"} & set(drawn)
        assert {"tram_lens", "tram_capture_fps"} <= set(drawn) and values == ({field} if field else set())
    wm.tram_lens = "AUTO"
