"""`tram batch`: inputs, the manifest and its resume, failures, Ctrl-C and kills, and real clips end to end.

The scheduler tests run a controllable child (tests/helpers/batch_child.py) in place of
`tram reconstruct`, so a failure, a crash or a hang is exact; the end-to-end tests run the real
engine on the 5-frame mmpose demo and compare with a plain `tram reconstruct` of it.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, shared_data

from tram_engine import batch, batch_manifest
from tram_engine.batch import BatchOptions, plan, run_batch
from tram_engine.batch_manifest import MANIFEST_NAME, Clip, Manifest, expand_inputs

TESTS = ROOT / "tests"


def touch(path: Path, data: bytes = b"x") -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return path


# ---------------------------------------------------------------- inputs

def test_inputs_videos_folders_list_files_and_duplicates(tmp_path):
    a_x, a_y = touch(tmp_path / "a" / "x.mp4"), touch(tmp_path / "a" / "y.MOV")
    touch(tmp_path / "a" / "notes.txt")                       # not a clip: ignored inside a folder
    b_x = touch(tmp_path / "b" / "x.mp4")
    frames = tmp_path / "shots" / "walk"
    touch(frames / "0001.jpg"), touch(frames / "0002.jpg")
    listing = tmp_path / "lists" / "clips.txt"
    touch(listing, b"# the clips\n\n../a/y.MOV\n" + str(frames).encode() + b"\n")
    clips = expand_inputs([tmp_path / "a", str(b_x), str(a_x), listing])
    # a/y.MOV comes twice (folder and list) and a/x.mp4 twice: each runs once, in first-seen order
    assert [(c.name, c.input) for c in clips] == [
        ("x-a", a_x.resolve()), ("y", a_y.resolve()), ("x-b", b_x.resolve()), ("walk", frames.resolve())]
    # a frame folder given itself is one clip; a folder of frame folders is one clip per folder
    assert [c.name for c in expand_inputs([frames])] == ["walk"]
    assert [c.name for c in expand_inputs([tmp_path / "shots"])] == ["walk"]


def test_clip_names_same_stem_same_parent_name_and_sticky_names(tmp_path):
    one, two = touch(tmp_path / "p" / "take" / "x.mp4"), touch(tmp_path / "r" / "take" / "x.mp4")
    names = [c.name for c in expand_inputs([one, two])]
    assert names[0] != names[1] and all(n.startswith("x-") and len(n) == len("x-") + 8 for n in names)
    assert names == [c.name for c in expand_inputs([one, two])]        # the same inputs, the same names
    # names an earlier run gave stay: the new x.mp4 cannot take "x" from the manifest's clip
    c = touch(tmp_path / "c" / "x.mp4")
    clips = expand_inputs([one, c], known={str(one.resolve()): "x"})
    assert [cl.name for cl in clips] == ["x", "x-c"]


@pytest.mark.parametrize("case", ["missing", "empty-folder", "list-missing-line", "nested-list", "empty-list"])
def test_bad_inputs_name_the_file(tmp_path, case):
    touch(tmp_path / "v.mp4")
    if case == "missing":
        inputs, where = [tmp_path / "nope.mp4"], "nope.mp4: no such file"
    elif case == "empty-folder":
        (tmp_path / "empty").mkdir()
        inputs, where = [tmp_path / "empty"], "empty: no videos"
    elif case == "list-missing-line":
        inputs, where = [touch(tmp_path / "l.txt", b"v.mp4\n\ngone.mp4\n")], "l.txt:3: gone.mp4: no such file"
    elif case == "nested-list":
        touch(tmp_path / "inner.txt", b"v.mp4\n")
        inputs, where = [touch(tmp_path / "l.txt", b"inner.txt\n")], "l.txt:1: inner.txt: not a video"
    else:
        inputs, where = [touch(tmp_path / "l.txt", b"# nothing\n")], "l.txt: the list names no clips"
    with pytest.raises(ValueError, match=where.replace(".", r"\.")):
        expand_inputs(inputs)


# ---------------------------------------------------------------- manifest

def test_manifest_round_trip_and_a_failed_write_keeps_the_old_file(tmp_path, monkeypatch):
    m = Manifest.load(tmp_path)
    m.clips["a"] = {"input": "/a.mp4", "state": "done", "error": "", "attempts": 1}
    m.save()
    before = (tmp_path / MANIFEST_NAME).read_bytes()
    assert Manifest.load(tmp_path).clips == m.clips

    def broken_replace(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(batch_manifest.os, "replace", broken_replace)
    m.clips["a"]["state"] = "failed"
    with pytest.raises(OSError):
        m.save()
    assert (tmp_path / MANIFEST_NAME).read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == [MANIFEST_NAME]      # no temp file left


@pytest.mark.parametrize("text,what", [("{not json", "not a readable tram batch manifest"),
                                       ('{"format": "other", "version": 1, "clips": {}}', "not a tram batch"),
                                       ('{"format": "tram-batch-manifest", "version": 1, "clips": '
                                        '{"a": {"input": "/a.mp4", "state": "halfway"}}}', "clip 'a' has no valid")])
def test_a_bad_manifest_is_named(tmp_path, text, what):
    (tmp_path / MANIFEST_NAME).write_text(text)
    with pytest.raises(ValueError, match=what) as info:
        Manifest.load(tmp_path)
    assert str(tmp_path / MANIFEST_NAME) in str(info.value)


def _manifest_with(tmp_path, states: dict, options=None) -> tuple[Manifest, list[Clip]]:
    m = Manifest.load(tmp_path)
    m.data["options"] = options if options is not None else []
    clips = []
    for name, state in states.items():
        clip = Clip(name, tmp_path / f"{name}.mp4")
        m.clips[name] = {"input": str(clip.input), "state": state, "error": "boom" if state == "failed" else "",
                         "attempts": 1}
        if name.endswith("_with_result"):
            touch(batch.clip_paths(tmp_path, name)["result"])
        clips.append(clip)
    return m, clips


def test_plan_resumes_what_was_left(tmp_path):
    states = {"done_with_result": "done", "done_lost": "done", "running": "running", "failed": "failed",
              "pending": "pending"}
    m, clips = _manifest_with(tmp_path, states)
    new = Clip("new", tmp_path / "new.mp4")
    todo = plan(clips + [new], m, BatchOptions(out=tmp_path))
    assert [c.name for c in todo] == ["done_lost", "running", "failed", "pending", "new"]
    saved = Manifest.load(tmp_path).clips
    assert {n: e["state"] for n, e in saved.items()} == {**{n: "pending" for n in states}, "done_with_result": "done",
                                                          "new": "pending"}
    # --no-retry: the failed clip stays failed with its error
    m, clips = _manifest_with(tmp_path / "b", states)
    todo = plan(clips, m, BatchOptions(out=tmp_path / "b", no_retry=True))
    assert "failed" not in [c.name for c in todo] and m.clips["failed"]["error"] == "boom"
    # other reconstruct options: a done clip is redone (its stage cache decides what really runs)
    m, clips = _manifest_with(tmp_path / "c", {"done_with_result": "done"}, options=["--end", "30"])
    assert [c.name for c in plan(clips, m, BatchOptions(out=tmp_path / "c", reconstruct_args=["--end", "40"]))] \
        == ["done_with_result"]
    # a done clip without its asked-for .blend is redone
    m, clips = _manifest_with(tmp_path / "d", {"done_with_result": "done"})
    assert len(plan(clips, m, BatchOptions(out=tmp_path / "d", blend=True))) == 1


# ---------------------------------------------------------------- scheduler (controllable child)

def _stand_in(monkeypatch, modes: dict, pid_dir: Path | None = None):
    """Each clip's only step runs helpers.batch_child in the mode named for the clip."""
    def steps(clip, options):
        paths = batch.clip_paths(options.out, clip.name)
        argv = ["helpers.batch_child", modes[clip.name], str(paths["result"])]
        return [("reconstruct", argv + ([str(pid_dir / f"{clip.name}.pid")] if pid_dir else []))]

    monkeypatch.setattr(batch, "clip_steps", steps)
    monkeypatch.setenv("PYTHONPATH", str(TESTS) + os.pathsep + os.environ.get("PYTHONPATH", ""))


def _clips(tmp_path, names) -> list[Path]:
    return [touch(tmp_path / "in" / f"{n}.mp4") for n in names]


def test_failures_are_recorded_and_do_not_stop_the_others(tmp_path, monkeypatch):
    modes = {"good": "ok", "bad": "fail", "empty": "no-person", "crashes": "crash", "good2": "ok"}
    _stand_in(monkeypatch, modes)
    out = tmp_path / "out"
    rows, code = run_batch(_clips(tmp_path, modes), BatchOptions(out=out, jobs=2), log=lambda m: None)
    assert code == 1
    by = {r["clip"]: r for r in rows}
    assert {n: r["state"] for n, r in by.items()} == {"good": "done", "bad": "failed", "empty": "failed",
                                                       "crashes": "failed", "good2": "done"}
    assert by["bad"]["error"].endswith("stand-in failure") and "exit code 2" in by["bad"]["error"]
    assert by["empty"]["error"] == "no person: no person found in frames 0..4"
    assert by["crashes"]["error"] == "reconstruct: killed by signal SIGKILL"
    assert by["good"]["frames"] == 20 and by["good"]["people"] == 1 and by["good"]["verdict"]
    assert Manifest.load(out).clips["bad"]["state"] == "failed"
    assert "exit code 2" in batch.format_rows(rows) and "2 done, 3 failed, 0 pending, of 5" in batch.format_rows(rows)

    # re-run: nothing done is run again, the failed are retried (and, fixed, succeed)
    result_stat = (out / "good" / "good.npz").stat().st_mtime_ns
    _stand_in(monkeypatch, {**modes, "bad": "ok"})
    rows, code = run_batch(_clips(tmp_path, modes), BatchOptions(out=out, jobs=2), log=lambda m: None)
    by = {r["clip"]: r for r in rows}
    assert (out / "good" / "good.npz").stat().st_mtime_ns == result_stat and by["good"]["attempts"] == 1
    assert by["bad"]["state"] == "done" and by["bad"]["attempts"] == 2 and by["crashes"]["attempts"] == 2
    assert code == 1                     # empty and crashes still fail
    rows, code = run_batch(_clips(tmp_path, modes), BatchOptions(out=out, no_retry=True), log=lambda m: None)
    assert code == 1 and {r["clip"]: r["attempts"] for r in rows}["crashes"] == 2      # --no-retry: not run


def test_a_second_driver_on_the_same_folder_is_refused(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    held = batch._lock(out)
    try:
        with pytest.raises(RuntimeError, match="another tram batch is running"):
            run_batch(_clips(tmp_path, ["a"]), BatchOptions(out=out))
    finally:
        held.close()


DRIVER = """
import sys
from pathlib import Path
from tram_engine import batch
batch.STOP_GRACE_S = 1.0
modes, pid_dir, out = {modes!r}, Path({pid_dir!r}), Path({out!r})
def steps(clip, options):
    result = batch.clip_paths(options.out, clip.name)["result"]
    pid_file = pid_dir / (clip.name + ".pid")
    return [("reconstruct", ["helpers.batch_child", modes[clip.name], str(result), str(pid_file)])]
batch.clip_steps = steps
rows, code = batch.run_batch(sys.argv[1:], batch.BatchOptions(out=out, jobs=2))
sys.exit(code)
"""


def _start_driver(tmp_path, modes):
    pid_dir = tmp_path / "pids"
    pid_dir.mkdir(exist_ok=True)
    out = tmp_path / "out"
    script = tmp_path / "driver.py"
    script.write_text(DRIVER.format(modes=modes, pid_dir=str(pid_dir), out=str(out)))
    env = dict(os.environ, PYTHONPATH=str(TESTS) + os.pathsep + str(ROOT))
    # As from a terminal: a test run started in the background inherits SIGINT ignored, which Python keeps.
    driver = subprocess.Popen([sys.executable, str(script), *map(str, _clips(tmp_path, modes))], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    pids = {}
    deadline = time.monotonic() + 120          # only bounds a hang; the test waits for the children's pid files
    while len(pids) < len(modes) and time.monotonic() < deadline and driver.poll() is None:
        for name in modes:
            f = pid_dir / f"{name}.pid"
            if name not in pids and f.is_file() and f.read_text():
                pids[name] = int(f.read_text())
        time.sleep(0.1)
    assert len(pids) == len(modes), driver.communicate()
    return driver, out, pids


def _gone(pid: int, wait_s: float = 60) -> bool:
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline:
        try:
            with open(f"/proc/{pid}/status") as fh:
                if "State:\tZ" in fh.read():
                    return True
        except FileNotFoundError:
            return True
        time.sleep(0.1)
    return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_sigint_stops_the_children_and_leaves_the_clips_pending(tmp_path, monkeypatch, sig):
    driver, out, pids = _start_driver(tmp_path, {"a": "wait", "b": "stubborn"})
    driver.send_signal(sig)
    _, err = driver.communicate(timeout=120)
    assert driver.returncode == batch.INTERRUPTED, err
    assert all(_gone(p) for p in pids.values())          # "b" ignored SIGINT and was killed after the grace
    entries = Manifest.load(out).clips
    assert {n: e["state"] for n, e in entries.items()} == {"a": "pending", "b": "pending"}
    # the re-run finishes them
    _stand_in(monkeypatch, {"a": "ok", "b": "ok"})
    rows, code = run_batch(_clips(tmp_path, ["a", "b"]), BatchOptions(out=out, jobs=2), log=lambda m: None)
    assert code == 0 and [r["attempts"] for r in rows] == [2, 2]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG and /proc are Linux's")
def test_a_killed_driver_takes_its_children_along_and_the_rerun_resumes(tmp_path, monkeypatch):
    driver, out, pids = _start_driver(tmp_path, {"a": "wait", "b": "wait"})
    driver.kill()
    driver.communicate(timeout=60)
    assert all(_gone(p) for p in pids.values())
    entries = Manifest.load(out).clips                    # the last whole manifest the driver wrote
    assert {n: e["state"] for n, e in entries.items()} == {"a": "running", "b": "running"}
    _stand_in(monkeypatch, {"a": "ok", "b": "fail"})
    rows, code = run_batch(_clips(tmp_path, ["a", "b"]), BatchOptions(out=out, jobs=2), log=lambda m: None)
    assert code == 1 and [(r["state"], r["attempts"]) for r in rows] == [("done", 2), ("failed", 2)]


# ---------------------------------------------------------------- real clips

def _arrays_and_header(path: Path):
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files if k != "header"}
        header = json.loads(bytes(z["header"]))

    def drop_timings(value):
        if isinstance(value, dict):
            return {k: drop_timings(v) for k, v in value.items() if not k.startswith("seconds")}
        return value

    return arrays, drop_timings(header)


def assert_same_result(a: Path, b: Path):
    arrays_a, header_a = _arrays_and_header(a)
    arrays_b, header_b = _arrays_and_header(b)
    assert sorted(arrays_a) == sorted(arrays_b)
    for key in arrays_a:
        assert np.array_equal(arrays_a[key], arrays_b[key]), key
    assert header_a == header_b


@pytest.fixture(scope="module")
def demo_reference(tmp_path_factory):
    """A plain `tram reconstruct` of the 5-frame mmpose demo."""
    video = shared_data("videos_people", "mmpose_demo.mp4")
    out = tmp_path_factory.mktemp("reference") / "mmpose_demo.npz"
    done = subprocess.run([sys.executable, "-m", "tram_engine", "reconstruct", str(video), "-o", str(out),
                           "--progress", "none"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return video, out


def _no_person_video(path: Path) -> Path:
    import cv2

    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10, (320, 240))
    for k in range(5):
        writer.write(np.full((240, 320, 3), 40 + 20 * k, np.uint8))      # plain grey: nobody
    writer.release()
    return path


def test_end_to_end_two_jobs_same_result_as_tram_reconstruct(tmp_path, demo_reference):
    video, reference = demo_reference
    broken = touch(tmp_path / "broken.mp4", b"\x00not a video" * 100)
    empty = _no_person_video(tmp_path / "empty.mp4")
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "tram_engine", "batch", str(video), str(broken), str(empty), "--out", str(out),
           "--jobs", "2", "--json"]
    done = subprocess.run(cmd, capture_output=True, text=True)
    assert done.returncode == 1, done.stderr
    rows = {r["clip"]: r for r in json.loads(done.stdout)["clips"]}
    assert rows["mmpose_demo"]["state"] == "done" and rows["mmpose_demo"]["frames"] == 5
    assert rows["broken"]["state"] == "failed" and "cannot be opened as a video" in rows["broken"]["error"]
    assert rows["empty"]["state"] == "failed" and rows["empty"]["error"].startswith("no person:")
    assert_same_result(out / "mmpose_demo" / "mmpose_demo.npz", reference)
    assert json.loads((out / MANIFEST_NAME).read_text())["clips"]["mmpose_demo"]["state"] == "done"


@pytest.mark.skipif(__import__("importlib").util.find_spec("ray") is None,
                    reason="ray is not installed (pip install 'tram-engine[ray]')")
def test_ray_local_same_result_as_tram_reconstruct(tmp_path, demo_reference):
    video, reference = demo_reference
    broken = touch(tmp_path / "broken.mp4", b"\x00not a video" * 100)
    out = tmp_path / "out"
    done = subprocess.run([sys.executable, "-m", "tram_engine", "batch", str(video), str(broken), "--out", str(out),
                           "--ray", "--json"], capture_output=True, text=True)
    assert done.returncode == 1, done.stderr
    rows = {r["clip"]: r for r in json.loads(done.stdout)["clips"]}
    assert rows["mmpose_demo"]["state"] == "done"
    assert rows["broken"]["state"] == "failed" and "cannot be opened as a video" in rows["broken"]["error"]
    assert_same_result(out / "mmpose_demo" / "mmpose_demo.npz", reference)
