"""`tram synth`: synthetic ground-truth scenes agree with their own pixels, are deterministic and cached.

Rendering tests use a tiny scene (48 frames, 320x180) cached by hash in <repo>/.cache/synth, so
after the first run they cost a fraction of a second; the first run renders a tiny scene and four
12-frame ones (about 1-2 min for a tiny scene on 2 cores, its colour pass most of it), and every run
renders one 12-frame scene afresh, to compare it with the cached one byte for byte.
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import shared_data

from tram_engine.skeleton import forward_kinematics, template_rest_joints
from tram_engine.synth import (
    SynthError,
    SynthSettings,
    body,
    camera_paths,
    environment,
    load_ground_truth,
    motion,
    settings_hash,
    synthesize,
)
from tram_engine.synth.plan import build_plan

TINY = {"frames": 48, "width": 320, "height": 180}
# TINY's size, a quarter of its frames (two keyframes): for the determinism test, which renders afresh on
# every run, and the two-people scene, which no other test uses.
SHORT = dict(TINY, frames=12)


def _motion_path() -> Path:
    return shared_data("human_motion", "amass_sample_human_body_prior", "amass_sample.npz")


def _require_renderer():
    _motion_path()
    if not os.environ.get("TRAM_BLENDER_PYTHON") and importlib.util.find_spec("bpy") is None:
        pytest.skip("no renderer: the PyPI bpy module (or $TRAM_BLENDER_PYTHON) is needed")


@pytest.fixture(scope="module")
def tiny():
    _require_renderer()
    return synthesize(SynthSettings(seed=0, **TINY))


@pytest.fixture(scope="module")
def tiny_gt(tiny):
    return load_ground_truth(tiny)


# ---------------------------------------------------------------------------------------------
# settings, motion, plan (numpy only)


def test_settings_defaults_validation_and_hash():
    s = SynthSettings(seed=3)
    assert (s.frames, s.width, s.height, s.focal, s.preset) == (240, 640, 360, 576.0, "walk-along")
    assert SynthSettings(preset="long").frames == 900
    assert SynthSettings.from_dict(s.to_dict()) == s
    assert settings_hash(s) == settings_hash(SynthSettings(seed=3, frames=240, focal=576))
    assert settings_hash(s) != settings_hash(SynthSettings(seed=4))
    assert settings_hash(s, "v1") != settings_hash(s, "v2")
    with pytest.raises(ValueError, match="preset"):
        SynthSettings(preset="dolly")
    with pytest.raises(ValueError, match="even"):
        SynthSettings(width=321)
    with pytest.raises(ValueError, match="unknown synth settings"):
        SynthSettings.from_dict({"seed": 1, "colour": "red"})


def test_missing_motion_data_is_a_clear_error(monkeypatch, tmp_path):
    monkeypatch.setenv("TRAM_SHARED_DATA", str(tmp_path))
    with pytest.raises(FileNotFoundError, match="shared human-motion data"):
        motion.motion_file("amass-hbp")
    with pytest.raises(FileNotFoundError, match="shared human-motion data"):
        synthesize(SynthSettings(**TINY), cache_dir=tmp_path / "cache")
    assert not (tmp_path / "cache").exists() or not any((tmp_path / "cache").iterdir())


def test_chained_motion_travels_without_jumps():
    clip = motion.load_amass(_motion_path())
    a, b = motion.find_loop(clip)
    assert b - a >= motion.MIN_LOOP_S * clip.fps
    R, t = motion.person_motion(clip, 900, 30.0, 1.7, np.random.default_rng(0))
    steps = np.linalg.norm(np.diff(t, axis=0), axis=1)
    assert steps.max() < 0.1                         # < 3 m/s at 30 fps: no jump at any seam
    assert np.linalg.norm(t[-1, :2] - t[0, :2]) > 15.0
    native = motion.resample(clip, 30.0, 120)
    joints, _ = forward_kinematics(template_rest_joints(), R, t)
    native_joints, _ = forward_kinematics(template_rest_joints(), native.rotations, native.trans)
    accel = np.linalg.norm(np.diff(joints, 2, axis=0), axis=-1).max()
    native_accel = np.linalg.norm(np.diff(native_joints, 2, axis=0), axis=-1).max()
    assert accel < 1.5 * native_accel                # chaining adds no spike beyond the clip's own
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-9)


def test_resample_keeps_native_frames_exactly():
    clip = motion.load_amass(_motion_path())
    out = motion.resample(clip, 30.0, 100)
    np.testing.assert_array_equal(out.rotations, clip.rotations[:400:4])
    np.testing.assert_array_equal(out.trans, clip.trans[:400:4])


@pytest.mark.parametrize("preset", ["walk-along", "orbit", "pan", "static", "long", "close-follow"])
def test_presets_frame_the_person(preset):
    s = SynthSettings(seed=5, preset=preset, frames=None if preset == "long" else 150)
    plan = build_plan(s, _motion_path())
    person = plan.people[0]
    joints, G = forward_kinematics(person.rest_joints, person.rotations, person.transl)
    np.testing.assert_array_equal(joints, person.joints)
    assert abs(body.lowest_point(person.parts, joints, G).min()) < 1e-9    # stands on z = 0
    assert 0.1 < person.contacts.mean() < 0.9
    uv = np.stack([_project(plan.K, plan.cam_R[f], plan.cam_T[f], joints[f]) for f in range(s.frames)])
    inside = (uv[..., 0] >= 0) & (uv[..., 0] < s.width) & (uv[..., 1] >= 0) & (uv[..., 1] < s.height)
    if preset == "close-follow":
        upper = [0, 1, 2, 3, 6, 9, 12, 13, 14, 15, 16, 17]        # the hips up stay in view
        assert inside[:, upper].mean() > 0.97
        box = np.ptp(np.clip(uv[..., 0], 0, s.width), axis=1) * np.ptp(np.clip(uv[..., 1], 0, s.height), axis=1)
        assert np.median(box) / (s.width * s.height) > 0.15       # the joints' box: walk-along's is 10%
    else:
        assert inside.mean() > 0.97
    np.testing.assert_allclose(np.linalg.det(plan.cam_R), 1.0, atol=1e-9)
    travel = np.linalg.norm(np.diff(plan.cam_T, axis=0), axis=1).sum()
    if preset == "static":
        assert np.all(plan.cam_R == plan.cam_R[0]) and np.all(plan.cam_T == plan.cam_T[0])
    elif preset == "pan":
        assert np.ptp(plan.cam_T, axis=0).max() < 0.25
        assert camera_paths.UP @ plan.cam_R[0][:, 0] < 0.1        # x axis stays near horizontal
    elif preset == "long":
        assert s.frames == 900 and travel > 20.0
    elif preset == "walk-along":
        assert np.linalg.norm(person.transl[-1, :2] - person.transl[0, :2]) > 2.5   # 5 s of walking


def test_props_never_block_the_view():
    plan = build_plan(SynthSettings(seed=2, frames=120, preset="orbit"), _motion_path())
    hits = 0
    for f in range(0, 120, 5):
        eye, target = plan.cam_T[f], plan.people[0].joints[f]
        for j in range(24):
            hits += np.isfinite(_box_hits(eye, (target[j] - eye)[None], plan.env.boxes, max_t=0.999)).any()
    assert hits == 0


def test_png_writer_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    grey = rng.integers(0, 256, (17, 23), dtype=np.uint8)
    rgb = environment.make_texture(rng, 64, "crate")
    environment.write_png(tmp_path / "g.png", grey)
    environment.write_png(tmp_path / "c.png", rgb)
    np.testing.assert_array_equal(cv2.imread(str(tmp_path / "g.png"), cv2.IMREAD_UNCHANGED), grey)
    np.testing.assert_array_equal(cv2.imread(str(tmp_path / "c.png"))[..., ::-1], rgb)


# ---------------------------------------------------------------------------------------------
# rendered scenes


def test_outputs_video_and_masks(tiny, tiny_gt):
    gt = tiny_gt
    F, W, H = 48, 320, 180
    assert gt.K.shape == (3, 3) and gt.cam_R.shape == (F, 3, 3) and gt.cam_T.shape == (F, 3)
    assert gt.joints_world.shape == (1, F, 24, 3) and gt.rotations.shape == (1, F, 24, 3, 3)
    assert gt.root_world.shape == (1, F, 3) and gt.rest_joints.shape == (1, 24, 3)
    assert gt.contacts.shape == (1, F, 2) and gt.contacts.dtype == bool
    assert gt.masks.shape == (F, H, W) and gt.masks.dtype == np.uint8
    np.testing.assert_array_equal(gt.keyframes, np.arange(0, F, 10))
    assert gt.depth.shape == (5, H, W) and gt.depth.dtype == np.float32
    assert gt.fps == 30.0 and gt.settings["seed"] == 0
    np.testing.assert_allclose(gt.K, [[288, 0, 160], [0, 288, 90], [0, 0, 1]])
    joints, _ = forward_kinematics(gt.rest_joints[0], gt.rotations[0], gt.transl[0])
    np.testing.assert_array_equal(joints, gt.joints_world[0])

    cap = cv2.VideoCapture(str(gt.video))
    assert cap.get(cv2.CAP_PROP_FRAME_COUNT) == F
    assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(30.0)
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(frame)
    cap.release()
    assert len(frames) == F and frames[0].shape == (H, W, 3)
    assert np.std(frames[0]) > 20                  # textured, not a blank frame

    pngs = sorted(gt.mask_dir.glob("*.png"))
    assert [p.name for p in pngs] == [f"{i:06d}.png" for i in range(F)]
    for i in (0, F // 2, F - 1):
        png = cv2.imread(str(pngs[i]), cv2.IMREAD_UNCHANGED)
        assert png.shape == (H, W) and png.dtype == np.uint8
        assert set(np.unique(png)) <= {0, 255}
        np.testing.assert_array_equal(png > 0, gt.masks[i] == 1)


def test_gt_joints_reproject_into_the_rendered_person(tiny_gt):
    gt = tiny_gt
    W, H = gt.image_size
    kernel = np.ones((5, 5), np.uint8)   # 2 px dilation
    for f in range(gt.num_frames):
        assert (gt.masks[f] > 0).sum() > 500
        uv = np.round(gt.project(gt.joints_world[0, f], f)).astype(int)
        ok = (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
        mask = cv2.dilate((gt.masks[f] == 1).astype(np.uint8), kernel)
        assert ok.sum() >= 20
        assert mask[uv[ok, 1], uv[ok, 0]].mean() >= 0.9, f"frame {f}"


def test_depth_is_planar_z_and_matches_ray_casts(tiny_gt):
    """Ray casts against the known floor, walls and boxes: Workbench's Z pass is the depth along
    the camera axis (planar z), not the ray length, to well within 1 %."""
    gt = tiny_gt
    W, H = gt.image_size
    v, u = np.mgrid[2:H - 2:3, 2:W - 2:3]
    rays_cam = np.stack([(u.ravel() - gt.K[0, 2]) / gt.K[0, 0], (v.ravel() - gt.K[1, 2]) / gt.K[1, 1],
                         np.ones(u.size)], axis=1)
    all_rel, ray_rel = [], []
    for i, f in enumerate(gt.keyframes):
        depth = gt.depth[i]
        person = cv2.dilate((gt.masks[f] > 0).astype(np.uint8), np.ones((7, 7), np.uint8))[v.ravel(), u.ravel()]
        rendered = depth[v.ravel(), u.ravel()]
        lo = cv2.erode(depth, np.ones((5, 5), np.uint8))[v.ravel(), u.ravel()]
        hi = cv2.dilate(depth, np.ones((5, 5), np.uint8))[v.ravel(), u.ravel()]
        keep = (person == 0) & (rendered > 0) & (hi < 1.03 * lo)      # off the person and off edges
        assert keep.sum() > 500
        dirs = rays_cam[keep] @ gt.cam_R[f].T
        t = np.minimum(_floor_hits(gt.cam_T[f], dirs, gt.floor), _box_hits(gt.cam_T[f], dirs, _boxes(gt)).min(1))
        assert np.isfinite(t).all()
        all_rel.append(np.abs(rendered[keep] - t) / t)
        ray_rel.append(np.abs(rendered[keep] - t * np.linalg.norm(rays_cam[keep], axis=1)) / t)
    rel = np.concatenate(all_rel)
    assert np.median(rel) < 1e-3
    assert np.mean(rel < 0.01) > 0.99
    assert np.median(np.concatenate(ray_rel)) > 0.02   # the ray-length reading would be off by far more


def test_same_seed_is_byte_identical_other_seed_differs(tmp_path):
    _require_renderer()
    cached = synthesize(SynthSettings(seed=0, **SHORT))
    again = synthesize(SynthSettings(seed=0, **SHORT), cache_dir=tmp_path)
    assert again != cached
    assert (again / "gt.npz").read_bytes() == (cached / "gt.npz").read_bytes()
    pngs = sorted((cached / "masks").glob("*.png"))
    assert len(pngs) == SHORT["frames"]
    for png in pngs:
        assert (again / "masks" / png.name).read_bytes() == png.read_bytes()
    other = load_ground_truth(synthesize(SynthSettings(seed=1, **SHORT)))
    first = load_ground_truth(cached)
    assert not np.allclose(other.cam_T, first.cam_T)
    assert not np.array_equal(other.masks, first.masks)
    assert not np.allclose(other.joints_world, first.joints_world)


def test_cache_is_reused_and_exported(tiny, tmp_path):
    # a renderer that cannot start: the scene can only come from the cache
    again = synthesize(SynthSettings(seed=0, **TINY), python="/nonexistent/python-that-would-fail")
    assert again == tiny
    out = synthesize(SynthSettings(seed=0, **TINY), out_dir=tmp_path / "scene", python="/nonexistent/python")
    assert out == tmp_path / "scene"
    assert (out / "gt.npz").read_bytes() == (tiny / "gt.npz").read_bytes()
    assert len(list((out / "masks").glob("*.png"))) == 48 and (out / "video.mp4").is_file()
    assert load_ground_truth(out).num_frames == 48


def test_failed_render_leaves_no_cache_folder(tmp_path):
    _motion_path()
    fake = tmp_path / "fake-python"
    fake.write_text("#!/bin/sh\necho 'something went wrong in the renderer' >&2\nexit 3\n")
    fake.chmod(0o755)
    cache = tmp_path / "cache"
    with pytest.raises(SynthError, match="something went wrong") as info:
        synthesize(SynthSettings(seed=9, **TINY), cache_dir=cache, python=str(fake))
    assert "exit code 3" in str(info.value)
    assert list(cache.iterdir()) == []
    with pytest.raises(SynthError, match="could not start"):
        synthesize(SynthSettings(seed=9, **TINY), cache_dir=cache, python=str(tmp_path / "missing"))
    assert list(cache.iterdir()) == []


def _fake_renderer(path: Path, body: str) -> str:
    path.write_text("#!/bin/sh\n" + body)
    path.chmod(0o755)
    return str(path)


def test_a_render_that_writes_nothing_is_stopped_as_hung(tmp_path):
    _motion_path()
    cache = tmp_path / "cache"
    silent = _fake_renderer(tmp_path / "silent", "echo started; exec sleep 600\n")
    with pytest.raises(SynthError, match=r"hung: no output for 1 s(.|\n)*started"):
        synthesize(SynthSettings(seed=9, **TINY), cache_dir=cache, python=silent, stall_seconds=1.0)
    assert list(cache.iterdir()) == []


def test_a_slow_render_that_keeps_writing_is_not_stopped(tmp_path):
    """Writes every 0.1 s for 3x the stall limit, then fails: the failure is its own, not a hang."""
    _motion_path()
    slow = _fake_renderer(tmp_path / "slow", 'for i in $(seq 60); do echo "frame $i"; sleep 0.1; done\n'
                                             'echo "renderer gave up" >&2; exit 4\n')
    with pytest.raises(SynthError, match="exit code 4") as info:
        synthesize(SynthSettings(seed=9, **TINY), cache_dir=tmp_path / "cache", python=slow, stall_seconds=2.0)
    assert "renderer gave up" in str(info.value) and "hung" not in str(info.value)


def test_two_people_have_their_own_mask_index():
    _require_renderer()
    gt = load_ground_truth(synthesize(SynthSettings(seed=4, num_people=2, preset="static", **SHORT)))
    assert gt.joints_world.shape[0] == 2
    assert set(np.unique(gt.masks)) == {0, 1, 2}
    png = cv2.imread(str(gt.mask_dir / "000000.png"), cv2.IMREAD_UNCHANGED)
    assert set(np.unique(png)) <= {0, 128, 255}
    W, H = gt.image_size
    for k in range(2):
        own, seen = [], 0
        for f in range(gt.num_frames):
            uv = np.round(gt.project(gt.joints_world[k, f], f)).astype(int)
            ok = (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
            if ok.sum() < 12:
                continue
            seen += 1
            anyone = cv2.dilate((gt.masks[f] > 0).astype(np.uint8), np.ones((5, 5), np.uint8))
            assert anyone[uv[ok, 1], uv[ok, 0]].mean() >= 0.9
            mine = cv2.dilate((gt.masks[f] == k + 1).astype(np.uint8), np.ones((5, 5), np.uint8))
            own.append(mine[uv[ok, 1], uv[ok, 0]].mean())
        assert seen > gt.num_frames // 2
        assert np.mean(own) > 0.8       # the index is the person's own (the other may cross in front)


@pytest.mark.slow
def test_full_size_walk_along_renders(tmp_path):
    _require_renderer()
    folder = synthesize(SynthSettings(seed=11), cache_dir=tmp_path)
    gt = load_ground_truth(folder)
    cap = cv2.VideoCapture(str(gt.video))
    assert cap.get(cv2.CAP_PROP_FRAME_COUNT) == 240
    assert (cap.get(cv2.CAP_PROP_FRAME_WIDTH), cap.get(cv2.CAP_PROP_FRAME_HEIGHT)) == (640, 360)
    assert gt.depth.shape == (24, 360, 640)


# ---------------------------------------------------------------------------------------------
# helpers


def _project(K, R, C, X):
    Xc = (X - C) @ R
    return (Xc[:, :2] / Xc[:, 2:3]) * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]


def _boxes(gt):
    return [environment.Box(tuple(r[:3]), tuple(r[3:6]), float(r[6]), "", 1.0) for r in gt.boxes]


def _floor_hits(origin, dirs, floor):
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(dirs[:, 2] < 0, -origin[2] / dirs[:, 2], np.inf)
    p = origin + t[:, None] * dirs
    inside = (p[:, 0] >= floor[0]) & (p[:, 0] <= floor[2]) & (p[:, 1] >= floor[1]) & (p[:, 1] <= floor[3])
    return np.where(inside, t, np.inf)


def _box_hits(origin, dirs, boxes, max_t=np.inf):
    """(N, M) ray parameter of the first hit of each ray with each upright box (slab test)."""
    out = np.full((len(dirs), len(boxes)), np.inf)
    for m, box in enumerate(boxes):
        c, s = np.cos(box.yaw), np.sin(box.yaw)
        to_local = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])
        o = to_local @ (origin - np.asarray(box.centre))
        d = dirs @ to_local.T
        half = np.asarray(box.size) / 2
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (-half - o) / d, (half - o) / d
        near = np.nanmax(np.minimum(t1, t2), axis=1)
        far = np.nanmin(np.maximum(t1, t2), axis=1)
        hit = (near <= far) & (near > 0) & (near < max_t)
        out[hit, m] = near[hit]
    return out


def test_synth_command_passes_the_motion_and_refuses_an_unknown_one(tmp_path, capsys):
    """`tram synth --motion procedural-walk` renders the plain walk (the job the renderer gets names
    it); an unknown motion is refused before anything renders."""
    from tram_engine.cli import main

    fake = _fake_renderer(tmp_path / "fake-python", 'cat "$3" >&2\nexit 3\n')   # $3: the job file
    args = ["synth", "--out", str(tmp_path / "scene"), "--frames", "6", "--size", "64x48",
            "--cache", str(tmp_path / "cache"), "--python", fake]
    assert main(args + ["--motion", "procedural-walk"]) == 1
    err = capsys.readouterr().err
    assert '"motion": "procedural-walk"' in err and "exit code 3" in err
    assert main(args + ["--motion", "jog"]) == 2
    assert "unknown motion 'jog'" in capsys.readouterr().err
    assert not (tmp_path / "scene").exists()
