"""VIMO: official key layout, TRAM's window schedule, cached == naive, crops and camera geometry."""

import dataclasses
import json

import numpy as np
import pytest
import torch

from helpers.checkpoints import manifest, state_dict_from_manifest, write_checkpoint
from helpers.synthetic import synthetic_smpl_arrays, write_smpl_pkl
from tram_engine.body.vimo import TINY, VIMO, load_vimo, rot6d_to_matrix, run_cached, run_naive, window_schedule
from tram_engine.body.vimo.crops import (IMAGENET_MEAN, IMAGENET_STD, bbox_features, box_centre_scale,
                                         camera_translation, crop)
from tram_engine.body.vimo.layers import SinusoidalPositions, ViTAttention
from tram_engine.cli import main
from tram_engine.models.checkpoint import CheckpointError, check_checkpoint


@pytest.fixture(scope="module")
def official_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("vimo") / "vimo_checkpoint.pth.tar"
    return write_checkpoint(path, state_dict_from_manifest("vimo"), entry="model")


def test_the_full_official_layout_loads_with_no_missing_or_unexpected_keys(official_file):
    report = check_checkpoint(official_file, "vimo")
    assert report.ok, report.format()
    official = manifest("vimo")["keys"]
    assert report.matched == len(official) - 10
    assert sorted(report.ignored) == sorted(k["name"] for k in official
                                            if k["name"].startswith("smpl.") or k["name"] == "initialized")


def test_the_loader_uses_the_files_values(official_file):
    model, state = load_vimo(official_file)
    for name in ("backbone.blocks.31.mlp.fc2.weight", "smpl_head.init_body_pose", "motion_module.l1.bias"):
        assert torch.equal(model.state_dict()[name], state[name])
    assert not model.training


def test_missing_unexpected_and_misshaped_keys_are_named(tmp_path, capsys):
    state = state_dict_from_manifest("vimo")
    del state["st_module.trans.layers.3.linear1.weight"]
    state["backbone.extra_head.weight"] = torch.zeros(3)
    state["smpl_head.decshape.weight"] = torch.zeros(11, 1024)
    path = write_checkpoint(tmp_path / "bad.pth", state, entry="model")
    report = check_checkpoint(path, "vimo")
    assert report.missing == ["st_module.trans.layers.3.linear1.weight"]
    assert report.unexpected == ["backbone.extra_head.weight"]
    assert report.mismatched == [("smpl_head.decshape.weight", (11, 1024), (10, 1024))]
    assert main(["models", "check", str(path), "--model", "vimo"]) == 1
    printed = capsys.readouterr().out
    assert "st_module.trans.layers.3.linear1.weight" in printed and "NOT OK" in printed
    with pytest.raises(CheckpointError, match="does not match"):
        load_vimo(path)


def test_cli_exit_codes_and_wrong_structures(official_file, tmp_path, capsys):
    assert main(["models", "check", str(official_file), "--model", "vimo", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["ok"] is True
    lightning = write_checkpoint(tmp_path / "hmr2.ckpt", {"backbone.pos_embed": torch.zeros(1)}, entry="state_dict")
    with pytest.raises(CheckpointError, match="'model' entry"):
        check_checkpoint(lightning, "vimo")
    junk = tmp_path / "junk.pth"
    junk.write_bytes(b"\x00" * 64)
    assert main(["models", "check", str(junk), "--model", "vimo"]) == 2
    assert "junk.pth" in capsys.readouterr().err


def test_window_schedule_is_trams():
    assert window_schedule(16) == [(0, list(range(16)))]
    plan = window_schedule(40)
    assert plan[0] == (0, list(range(9))) and plan[-1] == (24, list(range(8, 16)))
    emitted = [s + p for s, ps in plan for p in ps]
    assert emitted == list(range(40))
    assert all(ps == [8] for _, ps in plan[1:-1])
    with pytest.raises(ValueError):
        window_schedule(15)


def _strong_tiny(seed=0):
    """TINY with weights large enough that every output depends visibly on its window."""
    torch.manual_seed(seed)
    model = VIMO(TINY).eval()
    with torch.no_grad():
        for p in model.parameters():
            p.normal_(0.0, 0.3)
    return model


@pytest.mark.parametrize("length", [16, 17, 41])
def test_cached_backbone_equals_trams_sliding_window(length):
    model = _strong_tiny()
    crops = torch.randn(length, 3, 64, 64)
    bbox = torch.randn(length, 3)
    with torch.no_grad():
        naive = run_naive(model, crops, bbox)
        cached = run_cached(model, iter(crops), bbox, frame_batch=5, window_batch=3)
    for key in ("pose6d", "rotmat", "betas", "cam"):
        assert naive[key].shape[0] == length
        assert (naive[key] - cached[key]).abs().max() < 1e-5, key
    # the comparison can fail: the same frame seen from a neighbouring window differs clearly
    if length > 17:
        with torch.no_grad():
            other = model(crops[None, 1:17], bbox[None, 1:17])
        assert (other["pose6d"][0, 8] - naive["pose6d"][8]).abs().max() > 1e-3


def test_bf16_runs_the_backbone_in_bf16_and_stays_close():
    model = _strong_tiny(1)
    crops = torch.randn(16, 3, 64, 64)
    bbox = torch.randn(16, 3)
    with torch.no_grad():
        full = run_cached(model, iter(crops), bbox)
        half = run_cached(model, iter(crops), bbox, precision="bf16")
    diff = (full["pose6d"] - half["pose6d"]).abs().max()
    assert 0 < diff < 0.2
    with pytest.raises(ValueError, match="precision"):
        run_cached(model, iter(crops), bbox, precision="int8")


def test_rot6d_is_hmr2s_column_convention():
    x = torch.tensor([[2.0, 0, 0, 1, 3, 0]])
    R = rot6d_to_matrix(x)[0]
    np.testing.assert_allclose(R.numpy(), np.eye(3), atol=1e-7)   # a1 -> column 0, a2 -> column 1
    R = rot6d_to_matrix(torch.randn(50, 6))
    np.testing.assert_allclose((R.transpose(1, 2) @ R).numpy(), np.broadcast_to(np.eye(3), (50, 3, 3)), atol=1e-5)
    assert torch.allclose(torch.linalg.det(R), torch.ones(50), atol=1e-5)
    y = torch.tensor([[0.0, 1, 0, 1, 0, 0]])
    np.testing.assert_allclose(rot6d_to_matrix(y)[0, :, 0].numpy(), [0, 1, 0])


def test_positional_table_and_attention_maths():
    pe = SinusoidalPositions(8, max_len=10).pe[:, 0]
    pos, i = 7, 2
    assert pe[pos, 2 * i].item() == pytest.approx(np.sin(pos / 10000 ** (2 * i / 8)), abs=1e-6)
    assert pe[pos, 2 * i + 1].item() == pytest.approx(np.cos(pos / 10000 ** (2 * i / 8)), abs=1e-6)
    torch.manual_seed(3)
    attn = ViTAttention(8, heads=2)
    x = torch.randn(2, 5, 8)
    q, k, v = attn.qkv(x).reshape(2, 5, 3, 2, 4).unbind(2)
    w = torch.softmax(torch.einsum("bnhd,bmhd->bhnm", q, k) / 2.0, dim=-1)
    expected = attn.proj(torch.einsum("bhnm,bmhd->bnhd", w, v).reshape(2, 5, 8))
    assert torch.allclose(attn(x), expected, atol=1e-6)


def test_crop_geometry_and_normalisation():
    img = np.zeros((100, 120, 3), np.uint8)
    img[40:60, 50:70] = (0, 0, 255)                      # a red square (BGR) centred at (60, 50)
    out = crop(img, (60, 50), 40 / 200, size=40)           # TRAM's whole-pixel window: 41 px -> 40 px
    rgb = out.transpose(1, 2, 0) * IMAGENET_STD + IMAGENET_MEAN
    ys, xs = np.nonzero(rgb[..., 0] > 0.5)
    assert (ys.min(), ys.max(), xs.min(), xs.max()) == (11, 29, 11, 29)
    assert rgb[..., 2].max() < 1e-5                        # blue stays zero: BGR was turned into RGB
    corner = crop(img, (0, 0), 40 / 200, size=40)           # outside the image: zero padding
    np.testing.assert_allclose(corner[:, 0, 0], -IMAGENET_MEAN / IMAGENET_STD, atol=1e-6)
    centre, scale = box_centre_scale(np.array([[10, 20, 110, 70]]))
    np.testing.assert_allclose(centre, [[60, 45]])
    assert scale[0] == pytest.approx(100 / 200 * 1.2)


def test_translation_projects_the_root_where_the_weak_camera_puts_it():
    rng = np.random.default_rng(2)
    cam = torch.tensor(rng.uniform([0.5, -0.3, -0.3], [1.2, 0.3, 0.3], size=(6, 3)), dtype=torch.float64)
    centre = torch.tensor(rng.uniform(100, 900, size=(6, 2)))
    scale = torch.tensor(rng.uniform(0.5, 3.0, size=6))
    focal, principal = torch.tensor(1100.0, dtype=torch.float64), torch.tensor([640.0, 360.0], dtype=torch.float64)
    t = camera_translation(cam, centre, scale, focal, principal)
    u = focal * t[:, 0] / t[:, 2] + principal[0]
    v = focal * t[:, 1] / t[:, 2] + principal[1]
    b = 200 * scale
    # weak perspective: the root lands at crop-normalised s * (tx, ty), i.e. centre + s * t * b / 2
    np.testing.assert_allclose(u, centre[:, 0] + cam[:, 0] * cam[:, 1] * b / 2, rtol=1e-12)
    np.testing.assert_allclose(v, centre[:, 1] + cam[:, 0] * cam[:, 2] * b / 2, rtol=1e-12)
    np.testing.assert_allclose(t[:, 2], 2 * focal / (b * cam[:, 0]))
    feats = bbox_features(centre, scale, focal, principal)
    np.testing.assert_allclose(feats[:, 2], (b - 0.24 * 1100) / (0.06 * 1100))
    np.testing.assert_allclose(feats[:, 0], (centre[:, 0] - 640) / 1100 * 2.8)


def _tiny_checkpoint(path, model):
    torch.save({"model": model.state_dict(), "tram_config": dataclasses.asdict(TINY)}, path)
    return path


def test_body_backend_on_a_track_with_gaps_and_a_short_run(tmp_path):
    from tram_engine.body.paper import estimate_body, load_models
    from tram_engine.people.base import PeopleTrack

    rng = np.random.default_rng(5)
    ckpt = _tiny_checkpoint(tmp_path / "tiny.pth", _strong_tiny(2))
    smpl = write_smpl_pkl(tmp_path / "SMPL_NEUTRAL.pkl", synthetic_smpl_arrays(rng))
    model, layer = load_models(ckpt, smpl, torch.device("cpu"))
    F = 50
    detected = np.ones(F, bool)
    detected[20:24] = False        # runs: 0..19 (20 frames), 24..33 (10, short), gap, 38..49 (12, short)
    detected[34:38] = False
    boxes = np.tile([200.0, 100.0, 300.0, 380.0], (F, 1)) + rng.normal(scale=2, size=(F, 4))
    people = PeopleTrack(track_id=0, start=10, detected=detected, landmarks=np.ones((F, 33, 3)) * 0.8,
                         world_landmarks=np.zeros((F, 33, 3)), boxes=boxes, image_size=(640, 480))
    frames = ((10 + i, rng.integers(0, 255, size=(480, 640, 3), dtype=np.uint8)) for i in range(F))
    body = estimate_body(frames, people, np.array([700.0, 700, 320, 240]), model, layer)
    assert list(body.frames) == list(10 + np.flatnonzero(detected))
    assert body.rotmats_cam.shape == (detected.sum(), 24, 3, 3) and body.betas.shape == (detected.sum(), 10)
    assert len(body.warnings) == 2 and "padded" in body.warnings[0]
    np.testing.assert_allclose(body.rest_joints, layer.rest_joints(torch.tensor(body.betas.mean(0))[None].float())[0]
                               .numpy(), atol=1e-5)
    assert np.isfinite(body.transl_cam).all()
    # A zoom reaches VIMO's box features and its translation out of the crop: a steady 1.5x zoom is a
    # 1.5x longer lens, and a zoom that changes moves the bodies.
    def again(intrinsics, focal_scale=None):
        frames = ((10 + i, image) for i, image in enumerate(images))
        return estimate_body(frames, people, np.array(intrinsics), model, layer, focal_scale=focal_scale)
    images = [np.random.default_rng(i).integers(0, 255, size=(480, 640, 3), dtype=np.uint8) for i in range(F)]
    longer = again([1050.0, 1050, 320, 240])
    np.testing.assert_allclose(again([700.0, 700, 320, 240], np.full(F, 1.5)).transl_cam, longer.transl_cam, rtol=1e-5)
    zooming = again([700.0, 700, 320, 240], np.linspace(1.0, 2.0, F)).transl_cam
    assert np.abs(zooming - longer.transl_cam).max() > 0.01


class _RunsCode:
    def __reduce__(self):
        return (print, ("this must never run",))


def test_training_checkpoints_load_but_code_in_a_file_never_runs(tmp_path, capsys):
    state = state_dict_from_manifest("vimo")
    path = tmp_path / "vimo_checkpoint.pth.tar"
    # what TRAM's trainer stores next to the model: numpy permutation, metrics, optimizer state
    torch.save({"model": state, "epoch": 9, "dataperm": np.arange(12), "performance": np.float64(51.3),
                "optimizer": {"param_groups": [{"lr": 1e-5, "betas": (0.9, 0.999)}]}}, path)
    assert check_checkpoint(path, "vimo").ok
    evil = tmp_path / "evil.pth"
    torch.save({"model": state, "payload": _RunsCode()}, evil)
    with pytest.raises(CheckpointError, match="evil.pth: not a readable"):
        check_checkpoint(evil, "vimo")
    assert "must never run" not in capsys.readouterr().out
