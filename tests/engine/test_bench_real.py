"""`tram bench real` on one short real clip: the table row, the verdict, the picture."""

import json
import subprocess
import sys

import cv2
import numpy as np

from conftest import ROOT, shared_data
from tram_engine.bench_real import find_clips


def test_bench_real_on_one_short_clip(tmp_path):
    clip = shared_data("videos_people", "mmpose_demo.mp4")
    data = tmp_path / "clips"
    data.mkdir()
    (data / clip.name).symlink_to(clip)
    (data / "notes.txt").write_text("not a clip")
    pictures = tmp_path / "pictures"
    cmd = [sys.executable, "-m", "tram_engine.cli", "bench", "real", "--data", str(data), "--pictures", str(pictures),
           "--json"]
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=3600)  # a hang guard only
    assert done.returncode == 0, done.stderr[-2000:]
    runs = json.loads(done.stdout)
    assert [r["clip"] for r in runs] == ["mmpose_demo.mp4"] and not runs[0]["error"]
    run = runs[0]
    assert run["frames"] == 5
    person = run["numbers"]["people"][0]
    assert 1.25 < person["height_m"] < 1.9
    assert person["reprojection_pct_box"] < 10            # the fitted body lands on the detected person
    assert run["numbers"]["camera"]["hfov_deg"] > 0
    verdict = run["verdict"]
    assert verdict["ok"] == (not verdict["findings"])
    if verdict["ok"]:
        assert verdict["summary"] == "ok"
    else:
        assert verdict["summary"].startswith("FAIL (warned: ")
    assert all(f["warned"] for f in verdict["findings"])      # the pipeline wrote each failure as a warning
    picture = cv2.imread(str(pictures / "mmpose_demo.png"))
    assert picture is not None and picture.shape[1] > picture.shape[0]
    # the person's skeleton is drawn in its colour (BGR 60,180,255) on the frames
    assert np.all(np.abs(picture.astype(int) - [60, 180, 255]) < 8, axis=2).sum() > 50


def test_find_clips_takes_videos_and_frame_folders(tmp_path):
    (tmp_path / "a.mp4").write_bytes(b"")
    (tmp_path / "b.MOV").write_bytes(b"")
    (tmp_path / "c.txt").write_text("")
    frames = tmp_path / "d_frames"
    frames.mkdir()
    cv2.imwrite(str(frames / "000001.jpg"), np.zeros((8, 8, 3), np.uint8))
    (tmp_path / "empty").mkdir()
    assert [p.name for p in find_clips(tmp_path)] == ["a.mp4", "b.MOV", "d_frames"]


def test_bench_real_without_data_says_so(tmp_path):
    done = subprocess.run([sys.executable, "-m", "tram_engine.cli", "bench", "real", "--data", str(tmp_path)],
                          capture_output=True, text=True, cwd=ROOT, timeout=3600)  # a hang guard only
    assert done.returncode == 2 and "no videos or frame folders" in done.stderr


def test_bench_real_runs_the_backend_it_is_given(tmp_path):
    """--backend and --people-backend reach `tram reconstruct`: with an empty models folder every
    clip's row names the missing paper weights of each stage (the lite pipeline would have run)."""
    clip = shared_data("videos_people", "mmpose_demo.mp4")
    data = tmp_path / "clips"
    data.mkdir()
    (data / clip.name).symlink_to(clip)
    models = tmp_path / "models"
    models.mkdir()
    cmd = [sys.executable, "-m", "tram_engine.cli", "bench", "real", "--data", str(data), "--json",
           "--backend", "paper", "--models", str(models), "--people-backend", "paper"]
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=3600)  # a hang guard only
    assert done.returncode == 0, done.stderr[-2000:]
    (run,) = json.loads(done.stdout)
    assert "DROID-SLAM's weights" in run["error"] and "VIMO's checkpoint" in run["error"]
    assert "ViTDet COCO zoo" in run["error"]                # TRAM's people stage is opt-in
