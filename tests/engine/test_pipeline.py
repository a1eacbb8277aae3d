"""`tram reconstruct` end to end on a real video, resuming, progress lines and errors."""

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from conftest import rendered, shared_data
from tram_engine.contract import load_result
from tram_engine.world.contacts import check_consistency, sole_heights

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def tennis_run(tmp_path_factory):
    video = shared_data("videos_people", "gvhmr_tennis.mp4")
    out = tmp_path_factory.mktemp("tennis") / "tennis.blend"
    done = subprocess.run([sys.executable, "-m", "tram_engine", "reconstruct", str(video), "-o", str(out),
                           "--progress", "json"], capture_output=True, text=True, cwd=ROOT, timeout=3600)
    return video, out, done


def test_tennis_person_found_and_blend_written(tennis_run):
    video, out, done = tennis_run
    assert done.returncode == 0, done.stderr[-2000:]
    assert out.is_file() and out.stat().st_size > 50_000
    result = load_result(out.with_suffix(".npz"))
    assert result.source.fps == pytest.approx(29.83, abs=0.01)   # read from the video
    person = result.people[0]
    assert len(person.frames) / result.source.num_frames >= 0.95
    assert check_consistency(person) < 1e-4                       # joints follow from the stored parameters


def test_tennis_feet_stay_on_the_floor(tennis_run):
    _, out, _ = tennis_run
    person = load_result(out.with_suffix(".npz")).people[0]
    lower = sole_heights(person.joints_world).min(axis=1)
    within = float(np.mean(np.abs(lower) < 0.05))
    # Issue goal: 90%; measured 91.0% with the MoveNet people stage. The
    # misses are the two serve jumps, kept rather than flattened: frames 132-139 and 234-243 are in the
    # air (checked by eye), plus the take-off and landing frames around each.
    assert within >= 0.90


def test_progress_protocol(tennis_run):
    _, out, done = tennis_run
    messages = [json.loads(line) for line in done.stdout.splitlines() if line.startswith("{")]
    assert messages[0]["event"] == "start" and messages[0]["protocol"] == 1
    stages = {m["stage"] for m in messages if m["event"] == "progress"}
    assert {"people", "camera", "body", "world"} <= stages
    assert messages[-1] == {"event": "done", "result": str(out.with_suffix(".npz"))}


def test_rerun_resumes_from_the_stage_caches(tennis_run):
    video, out, _ = tennis_run
    cache = out.parent / "tennis.tram-cache"
    stamps = {p.name: p.stat().st_mtime for p in cache.iterdir()}
    done = subprocess.run([sys.executable, "-m", "tram_engine", "reconstruct", str(video), "-o",
                           str(out.with_suffix(".npz")), "--progress", "none"], capture_output=True, text=True,
                          cwd=ROOT, timeout=3600)
    assert done.returncode == 0, done.stderr[-2000:]
    assert {p.name: p.stat().st_mtime for p in cache.iterdir()} == stamps   # no stage recomputed
    # A changed setting redoes only the stages that depend on it.
    done = subprocess.run([sys.executable, "-m", "tram_engine", "reconstruct", str(video), "-o",
                           str(out.with_suffix(".npz")), "--height", "1.85", "--progress", "none"],
                          capture_output=True, text=True, cwd=ROOT, timeout=3600)
    assert done.returncode == 0
    names = sorted(p.name.split("-")[0] for p in cache.iterdir())
    assert names == ["body", "body", "camera", "people"]


def test_paper_body_backend_reuses_the_other_stages(tennis_run, tmp_path):
    """`--backend paper` with a tiny VIMO checkpoint (our key layout, random weights) and a test SMPL file."""
    import dataclasses
    import shutil

    import torch

    from helpers.synthetic import synthetic_smpl_arrays, write_smpl_pkl
    from tram_engine.body.vimo import TINY, VIMO
    from tram_engine.models.registry import NPM_HUMAN_MODELS, default_models_dir
    from tram_engine.pipeline import ReconstructOptions, reconstruct

    video, out, _ = tennis_run
    cache = tmp_path / "cache"
    shutil.copytree(out.parent / "tennis.tram-cache", cache)
    before = {p.name: p.stat().st_mtime for p in cache.iterdir()}
    models = tmp_path / "models"
    finders = default_models_dir() / NPM_HUMAN_MODELS
    if finders.is_dir():   # the CLI run used the installed person finder: this run must find the same one
        (models / NPM_HUMAN_MODELS).parent.mkdir(parents=True)
        (models / NPM_HUMAN_MODELS).symlink_to(finders)
    with pytest.raises(ValueError, match="vimo_checkpoint.pth.tar"):
        reconstruct(video, tmp_path / "shot.npz", ReconstructOptions(backend="paper", models=str(models),
                                                                      cache_dir=str(cache), camera_backend="lite"))
    (models / "smpl").mkdir(parents=True)
    torch.manual_seed(0)
    torch.save({"model": VIMO(TINY).state_dict(), "tram_config": dataclasses.asdict(TINY)},
               models / "vimo_checkpoint.pth.tar")
    with pytest.raises(ValueError, match="SMPL_NEUTRAL.pkl"):     # found before any stage runs
        reconstruct(video, tmp_path / "shot.npz", ReconstructOptions(
            backend="paper", models=str(models), cache_dir=str(cache), depth_model="none", camera_backend="lite"))
    write_smpl_pkl(models / "smpl" / "SMPL_NEUTRAL.pkl", synthetic_smpl_arrays(np.random.default_rng(0)))
    result = reconstruct(video, tmp_path / "shot.npz", ReconstructOptions(
        backend="paper", models=str(models), cache_dir=str(cache), depth_model="none", camera_backend="lite"))
    person = result.people[0]
    assert result.backends["body"] == "paper:vimo" and person.body_model == "smpl"
    lite = load_result(out.with_suffix(".npz")).people[0]
    np.testing.assert_array_equal(person.frames, lite.frames)     # same people stage, every detected frame
    assert np.ptp(person.betas, axis=0).max() > 0                  # per-frame shape from the network
    assert check_consistency(person) < 1e-4
    after = {p.name: p.stat().st_mtime for p in cache.iterdir()}
    added = set(after) - set(before)
    assert len(added) == 1 and added.pop().startswith("body")     # only the body stage ran
    assert all(after[name] == stamp for name, stamp in before.items())


def test_a_stage_redone_under_the_same_key_redoes_the_stages_after_it(tennis_run, tmp_path):
    """A release that changes a stage's code but forgets its key: the camera folder keeps its name but
    holds another camera, so the body fitted to the old camera must not come back."""
    import shutil

    from tram_engine.pipeline import ReconstructOptions, _load_camera, _save_camera, _Stage, reconstruct

    video, out, _ = tennis_run
    cache = tmp_path / "cache"
    shutil.copytree(out.parent / "tennis.tram-cache", cache)
    first = reconstruct(video, tmp_path / "a.npz", ReconstructOptions(cache_dir=str(cache)))
    bodies = set(cache.glob("body-*"))
    (camera_dir,) = cache.glob("camera-*")
    camera = _load_camera(camera_dir / "camera.npz")
    camera.intrinsics = camera.intrinsics * np.array([1.1, 1.1, 1.0, 1.0])
    _save_camera(camera, camera_dir / "camera.npz")
    _Stage(cache, *camera_dir.name.split("-", 1)).finish(camera_dir / "camera.npz")
    second = reconstruct(video, tmp_path / "b.npz", ReconstructOptions(cache_dir=str(cache)))
    assert len(set(cache.glob("body-*")) - bodies) == 1
    assert second.camera.intrinsics[0] == pytest.approx(1.1 * first.camera.intrinsics[0])
    # The body was fitted again with the new focal: the person stands farther from the camera.
    def depth(result):
        person = result.people[0]
        return np.median(np.linalg.norm(person.joints_world[:, 0] - result.camera.t[person.frames], axis=1))

    assert depth(second) > 1.03 * depth(first)


def test_a_lens_the_user_knows_is_the_camera_focal(tennis_run, tmp_path):
    from tram_engine.pipeline import ReconstructOptions, reconstruct

    video, out, _ = tennis_run
    result = reconstruct(video, tmp_path / "a.npz", ReconstructOptions(end=40, lens_mm=26, cache_dir=str(tmp_path)))
    W, H = result.source.width, result.source.height
    assert result.camera.intrinsics[0] == pytest.approx(26 * np.hypot(W, H) / 43.267, rel=1e-4)
    assert result.camera.intrinsics[1] == result.camera.intrinsics[0]
    assert result.camera.focal_source == "user" and result.settings["lens_mm"] == 26
    command = ["reconstruct", str(video), "-o", str(tmp_path / "b.npz"), "--focal", "900", "--fov", "60"]
    done = subprocess.run([sys.executable, "-m", "tram_engine", *command], capture_output=True, text=True, cwd=ROOT,
                          timeout=600)
    assert done.returncode == 2 and "error: give one of --focal, --fov" in done.stderr
    assert not (tmp_path / "b.tram-cache").exists()          # refused before any stage ran


def test_a_capture_rate_puts_speeds_on_the_real_clock_and_keeps_the_video_timing(tennis_run, tmp_path):
    """Told the tennis clip was filmed at twice the rate it plays, the same steps take half the time."""
    import shutil

    from tram_engine.metrics.plausibility import measure
    from tram_engine.pipeline import ReconstructOptions, reconstruct

    video, out, _ = tennis_run
    cache = tmp_path / "cache"
    shutil.copytree(out.parent / "tennis.tram-cache", cache)
    # The run to compare with, from the same caches and settings (an earlier test rewrote tennis.npz
    # with another --height, which changes the body's size and so its speed).
    plain = reconstruct(video, tmp_path / "plain.npz", ReconstructOptions(cache_dir=str(cache)))
    slow = reconstruct(video, tmp_path / "slow.npz", ReconstructOptions(cache_dir=str(cache),
                                                                          capture_fps=2 * plain.source.fps))
    assert slow.source.fps == plain.source.fps and slow.source.capture_fps == 2 * plain.source.fps
    assert load_result(tmp_path / "slow.npz").source.capture_fps == 2 * plain.source.fps
    np.testing.assert_array_equal(slow.people[0].frames, plain.people[0].frames)
    speed = [measure(r)["people"][0]["root_speed_median_mps"] for r in (plain, slow)]
    assert speed[1] / speed[0] == pytest.approx(2.0, rel=0.25)


def test_paper_scale_comes_from_the_depth_model(tmp_path, monkeypatch):
    """On a moving camera (rendered tiny walk-along) the camera stage runs the depth backend on its
    keyframes and the person-based scale is skipped."""
    import dataclasses

    import torch

    from helpers.synthetic import synthetic_smpl_arrays, write_smpl_pkl
    from tram_engine.bench import SUITES
    from tram_engine.body.vimo import TINY, VIMO
    from tram_engine.depth import backends
    from tram_engine.depth.base import DepthBackend
    from tram_engine.pipeline import ReconstructOptions, reconstruct

    class FlatDepth(DepthBackend):
        """Not a model: every pixel 4 m away, enough to check the wiring."""
        name = "flat"
        calls = 0

        def predict(self, images, frame_ids=None):
            self.calls += len(images)
            return np.full(images.shape[:3], 4.0, np.float32)

    gt = rendered(SUITES["ci"][0])
    flat = FlatDepth()
    monkeypatch.setattr(backends, "open_depth_backend", lambda *a, **k: flat)
    models = tmp_path / "models"
    (models / "smpl").mkdir(parents=True)
    torch.save({"model": VIMO(TINY).state_dict(), "tram_config": dataclasses.asdict(TINY)},
               models / "vimo_checkpoint.pth.tar")
    write_smpl_pkl(models / "smpl" / "SMPL_NEUTRAL.pkl", synthetic_smpl_arrays(np.random.default_rng(0)))
    (models / "ZoeD_M12_N.pt").write_bytes(b"stand-in")
    with pytest.raises(ValueError, match="droid.pth"):        # the whole paper backend needs DROID's weights
        reconstruct(gt.video, tmp_path / "shot.npz", ReconstructOptions(backend="paper", models=str(models)))
    result = reconstruct(gt.video, tmp_path / "shot.npz",
                         ReconstructOptions(backend="paper", camera_backend="lite", models=str(models)))
    assert not result.camera.static
    assert result.camera.scale_source == "depth:flat" and result.backends["scale"] == "paper:flat"
    scale = result.extra["scale"]
    assert scale["depth_model"] == "flat" and flat.calls == len(scale["keyframe_scales"]) > 1   # keyframes only
    assert result.camera.scale == pytest.approx(scale["scale"])


def _texture_video(path: Path, frames=20):
    rng = np.random.default_rng(0)
    base = cv2.resize(rng.uniform(0, 255, (30, 40)).astype(np.uint8), (640, 480), interpolation=cv2.INTER_CUBIC)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 25.0, (320, 240))
    for i in range(frames):
        writer.write(cv2.cvtColor(base[i:i + 240, i:i + 320], cv2.COLOR_GRAY2BGR))
    writer.release()
    return path


def test_no_person_is_a_clear_error(tmp_path):
    video = _texture_video(tmp_path / "empty.mp4")
    done = subprocess.run([sys.executable, "-m", "tram_engine", "reconstruct", str(video), "-o",
                           str(tmp_path / "x.npz"), "--progress", "none"], capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 3
    assert "empty.mp4: no person found" in done.stderr
    assert not (tmp_path / "x.npz").exists()


def test_unreadable_video_and_bad_output(tmp_path):
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"\x00" * 64)
    done = subprocess.run([sys.executable, "-m", "tram_engine", "reconstruct", str(bad), "-o",
                           str(tmp_path / "x.npz")], capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 2 and "bad.mp4" in done.stderr and "Traceback" not in done.stderr
    done = subprocess.run([sys.executable, "-m", "tram_engine", "reconstruct", str(bad), "-o",
                           str(tmp_path / "x.fbx")], capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 2 and "must end in .npz" in done.stderr
