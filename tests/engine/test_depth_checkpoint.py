"""ZoeD_N against the official key layout (../shared/docs/checkpoints/zoedepth_n_state_dict.json).

The full-size model is only ever built on the meta device here; checkpoints are manifest-shaped
files of a few MB (tests/helpers/checkpoints.py).
"""

import json

import pytest
import torch

from helpers.checkpoints import manifest, state_dict_from_manifest, write_checkpoint
from tram_engine.cli import main
from tram_engine.depth.beit import relative_position_index
from tram_engine.depth.zoedepth import ZoeConfig, ZoeDepthBackend, ZoeDepthN, infer, load_zoedepth, prepare_state_dict
from tram_engine.models.checkpoint import (CheckpointError, build_on_meta, check_checkpoint, checkpoint_spec,
                                           module_shapes)

INDEX = "core.core.pretrained.model.blocks.{}.attn.relative_position_index"


def test_module_matches_every_official_name_shape_and_count():
    official = manifest("zoedepth_n")
    ours = build_on_meta(ZoeDepthN)
    shapes = module_shapes(ours)
    assert shapes == {k["name"]: tuple(k["shape"]) for k in official["keys"]}
    params = sum(p.numel() for p in ours.parameters())
    assert params == official["summary"]["total_parameters"] == 344_816_746
    kinds = {name for name, _ in ours.named_buffers()}
    assert kinds == {k["name"] for k in official["keys"] if k["kind"] == "buffer"}


def test_models_check_cli_accepts_official_layout(tmp_path, capsys):
    path = write_checkpoint(tmp_path / "ZoeD_M12_N.pt", state_dict_from_manifest("zoedepth_n"), "model")
    assert main(["models", "check", str(path), "--model", "zoedepth", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["ok"] and report["matched"] == 535
    assert report["missing"] == report["unexpected"] == report["mismatched"] == []


def test_file_without_index_buffers_and_with_module_prefix(tmp_path):
    """timm >= 0.9 saves no relative_position_index; a DDP save adds 'module.'. Both load."""
    state = {f"module.{k}": v for k, v in state_dict_from_manifest("zoedepth_n").items()
             if not k.endswith("relative_position_index")}
    assert len(state) == 535 - 24
    path = write_checkpoint(tmp_path / "timm09.pt", state, None)     # a bare state_dict, no "model" entry
    report = check_checkpoint(path, "zoedepth")
    assert report.ok and report.matched == 535
    prepared = prepare_state_dict(torch.load(path, weights_only=True))
    assert torch.equal(prepared[INDEX.format(7)], relative_position_index(24, 24))


def test_misshaped_and_missing_keys_are_named(tmp_path):
    state = state_dict_from_manifest("zoedepth_n")
    bad = "core.core.scratch.refinenet2.out_conv.weight"
    state[bad] = torch.zeros(256, 128, 1, 1)
    del state["attractors.2._net.2.bias"]
    state["conv3.weight"] = torch.zeros(1)
    path = write_checkpoint(tmp_path / "bad.pt", state, "model")
    report = check_checkpoint(path, "zoedepth")
    assert not report.ok
    assert report.missing == ["attractors.2._net.2.bias"]
    assert report.unexpected == ["conv3.weight"]
    assert report.mismatched == [(bad, (256, 128, 1, 1), (256, 256, 1, 1))]
    # a block without its bias table gets no index filled in: the missing table is what is reported
    del state["core.core.pretrained.model.blocks.3.attn.relative_position_bias_table"]
    del state[INDEX.format(3)]
    report = check_checkpoint(write_checkpoint(tmp_path / "bad2.pt", state, "model"), "zoedepth")
    assert "core.core.pretrained.model.blocks.3.attn.relative_position_bias_table" in report.missing
    assert INDEX.format(3) in report.missing


def test_loader_refuses_by_name_and_loads_values(tmp_path):
    state = state_dict_from_manifest("zoedepth_n")
    del state["seed_projector._net.0.bias"]
    path = write_checkpoint(tmp_path / "short.pt", state, "model")
    with pytest.raises(CheckpointError, match=r"short\.pt.*\n(.*\n)*.*seed_projector\._net\.0\.bias"):
        load_zoedepth(path)
    with pytest.raises(CheckpointError, match="absent.pt: no such checkpoint"):
        ZoeDepthBackend.from_checkpoint(tmp_path / "absent.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="junk.pt"):
        load_zoedepth(tmp_path / "junk.pt")


def test_spec_is_registered():
    spec = checkpoint_spec("zoedepth")
    assert spec.name == "zoedepth" and spec.ignored_prefixes == ()


def test_load_copies_every_value(tmp_path):
    """Saved from one tiny model (DDP-style 'module.' keys), loaded into a fresh one: same outputs."""
    cfg = ZoeConfig.tiny()
    torch.manual_seed(0)
    source = ZoeDepthN(cfg).eval()
    for p in source.parameters():
        p.data.normal_(0, 0.2)
    path = tmp_path / "tiny.pt"
    torch.save({"model": {f"module.{k}": v for k, v in source.state_dict().items()}, "epoch": 1}, path)
    loaded = load_zoedepth(path, cfg=cfg)
    x = torch.rand(1, 3, 40, 56, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        assert torch.equal(loaded(x), source(x))


def test_full_size_forward_shapes_on_meta():
    """The full model at TRAM's SLAM size, shapes only (meta tensors, nothing allocated): the
    padded 686x404 keyframe runs at 640x384, i.e. 24x40 patches, with the bias tables resized."""
    with torch.device("meta"):
        model = ZoeDepthN()
        mid = model.core(torch.empty(2, 3, 404, 686))
        depth = infer(model, torch.empty(1, 3, 328, 584))
    assert tuple(mid["out_conv"].shape) == (2, 32, 384, 640) and tuple(mid["rel_depth"].shape) == (2, 384, 640)
    assert tuple(mid["l4_rn"].shape) == (2, 256, 12, 20)
    assert [tuple(p.shape[1:]) for p in mid["fusion"]] == [(256, 24, 40), (256, 48, 80), (256, 96, 160),
                                                           (256, 192, 320)]
    assert tuple(depth.shape) == (1, 1, 328, 584)
