"""DroidNet modules: the official droid.pth layout (../shared/docs/checkpoints/droid_state_dict.json),
TRAM's prefix strip and row trim, and small numeric checks of correlation and upsampling."""

from __future__ import annotations

import json

import pytest
import torch
import torch.nn.functional as F

from helpers.checkpoints import manifest, state_dict_from_manifest, write_checkpoint
from tram_engine.camera.droid import TRIMMED, prepare_droid_state
from tram_engine.camera.droid.corr import CorrPyramid, OnTheFlyCorr
from tram_engine.camera.droid.net import DroidNet, convex_upsample
from tram_engine.cli import main
from tram_engine.models.checkpoint import (CheckpointError, build_on_meta, check_checkpoint, checkpoint_spec,
                                           load_into, module_shapes)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_module_has_every_official_name_and_shape():
    official = manifest("droid")
    ours = module_shapes(build_on_meta(DroidNet))
    assert ours == {k["name"]: tuple(k["shape"]) for k in official["keys"]}
    params = sum(p.numel() for p in build_on_meta(DroidNet).parameters())
    assert params == official["summary"]["total_parameters"] == 4_002_565


@pytest.mark.parametrize("rows", [3, 2, 5])
def test_released_layout_loads_exactly_after_trimming(tmp_path, capsys, rows):
    """The file as released: `module.` on every key and, per user reports, 3 rows on the four
    trimmed tensors; any row count >= 2 is trimmed like TRAM's loader does."""
    state = state_dict_from_manifest("droid")
    assert all(k.startswith("module.") for k in state)
    for key in TRIMMED:
        shape = (rows,) + tuple(state[f"module.{key}"].shape[1:])
        state[f"module.{key}"] = torch.randn(shape)
    path = write_checkpoint(tmp_path / "droid.pth", state, None)
    assert main(["models", "check", str(path), "--model", "droid", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["ok"] and report["matched"] == 102
    assert report["missing"] == report["unexpected"] == report["mismatched"] == []


def test_loading_puts_the_first_two_rows_into_the_heads(tmp_path):
    state = state_dict_from_manifest("droid")
    w = torch.randn(3, 128, 3, 3)
    state["module.update.delta.2.weight"] = w
    net = DroidNet()
    load_into(net, checkpoint_spec("droid"), torch.load(write_checkpoint(tmp_path / "d.pth", state, None),
                                                        weights_only=True))
    assert torch.equal(net.update.delta[2].weight.data, w[:2])
    assert torch.equal(net.fnet.conv1.bias.data, state["module.fnet.conv1.bias"])


def test_wrong_shape_missing_and_unexpected_keys_are_named(tmp_path):
    state = state_dict_from_manifest("droid")
    state["module.update.gru.convz.weight"] = torch.zeros(128, 320, 3, 3)    # an older GRU input width
    del state["module.update.agg.eta.0.bias"]
    state["module.update.weight.2.bias"] = torch.zeros(1)                   # too few rows to trim
    state["module.extra.weight"] = torch.zeros(3)
    path = write_checkpoint(tmp_path / "bad.pth", state, None)
    report = check_checkpoint(path, "droid")
    assert not report.ok
    assert report.missing == ["update.agg.eta.0.bias"]
    assert report.unexpected == ["extra.weight"]
    assert sorted(n for n, _, _ in report.mismatched) == ["update.gru.convz.weight", "update.weight.2.bias"]
    text = report.format()
    assert "update.gru.convz.weight: file [128, 320, 3, 3] vs module [128, 448, 3, 3]" in text
    with pytest.raises(CheckpointError, match="update.agg.eta.0.bias"):
        load_into(DroidNet(), checkpoint_spec("droid"), torch.load(path, weights_only=True), str(path))


def test_a_non_state_dict_file_is_a_clear_error(tmp_path):
    path = tmp_path / "list.pth"
    torch.save([1, 2, 3], path)
    with pytest.raises(CheckpointError, match="expected a state_dict"):
        check_checkpoint(path, "droid")
    assert prepare_droid_state({"a.module.b": torch.zeros(1)}).keys() == {"a.b"}


def _brute_force_lookup(f1, f2, coords, levels=4, radius=3):
    """Per pixel and offset: correlate with the pooled target map read by explicit bilinear
    weights (zero outside), channels ordered x offset outer."""
    E, C, h, w = f1.shape
    out = torch.zeros(E, levels * (2 * radius + 1) ** 2, h, w, dtype=f1.dtype)
    for e in range(E):
        target = f2[e]
        for lvl in range(levels):
            H2, W2 = target.shape[1:]
            for y in range(h):
                for x in range(w):
                    cx, cy = coords[e, y, x] / 2 ** lvl
                    ch = lvl * 49
                    for ox in range(-radius, radius + 1):
                        for oy in range(-radius, radius + 1):
                            px, py = float(cx) + ox, float(cy) + oy
                            x0, y0 = int(torch.floor(torch.tensor(px))), int(torch.floor(torch.tensor(py)))
                            acc = torch.zeros(C, dtype=f1.dtype)
                            for xx, yy, wt in ((x0, y0, (1 - (px - x0)) * (1 - (py - y0))),
                                               (x0 + 1, y0, (px - x0) * (1 - (py - y0))),
                                               (x0, y0 + 1, (1 - (px - x0)) * (py - y0)),
                                               (x0 + 1, y0 + 1, (px - x0) * (py - y0))):
                                if 0 <= xx < W2 and 0 <= yy < H2:
                                    acc += wt * target[:, yy, xx]
                            out[e, ch, y, x] = (f1[e, :, y, x] / 4 * acc / 4).sum()
                            ch += 1
            if lvl < levels - 1:
                target = F.avg_pool2d(target[None], 2, stride=2)[0]
    return out


def test_correlation_lookup_matches_brute_force_and_on_the_fly_matches_dense():
    gen = torch.Generator().manual_seed(0)
    h, w = 9, 12          # odd height: the pooled levels floor (9, 4, 2, 1)
    fmaps = torch.randn(3, 16, h, w, generator=gen, dtype=torch.float64)
    ii, jj = torch.tensor([0, 1]), torch.tensor([1, 2])
    coords = torch.rand(2, h, w, 2, generator=gen, dtype=torch.float64) * torch.tensor([w + 4.0, h + 4.0]) - 2
    dense = CorrPyramid(fmaps[ii], fmaps[jj])(coords)
    assert dense.shape == (2, 196, h, w)
    ref = _brute_force_lookup(fmaps[ii], fmaps[jj], coords)
    assert torch.allclose(dense, ref, atol=1e-10)
    alt = OnTheFlyCorr(fmaps, chunk=1)(coords, ii, jj)
    assert torch.allclose(alt, dense, atol=1e-10)


def test_convex_upsampling_of_a_constant_is_constant_inside_and_follows_the_mask():
    gen = torch.Generator().manual_seed(1)
    data = torch.full((2, 5, 6), 0.7)
    mask = torch.randn(2, 576, 5, 6, generator=gen)
    up = convex_upsample(data, mask)
    assert up.shape == (2, 40, 48)
    assert torch.allclose(up[:, 8:-8, 8:-8], torch.full_like(up[:, 8:-8, 8:-8], 0.7), atol=1e-6)
    # a mask that puts all weight on the right-hand neighbour (3x3 index 5) shifts by one cell
    field = torch.arange(30.0).reshape(1, 5, 6)
    one_hot = torch.full((1, 9, 8, 8, 5, 6), -1e4)
    one_hot[:, 5] = 0.0
    shifted = convex_upsample(field, one_hot.reshape(1, 576, 5, 6))
    assert torch.allclose(shifted[0, ::8, ::8][:, :-1], field[0, :, 1:])
    assert torch.allclose(shifted[0, 3::8, 7::8][:, -1], torch.zeros(5))          # zero padding past the edge


def test_update_operator_shapes_ranges_and_per_source_aggregation():
    torch.manual_seed(0)
    net = DroidNet().eval()
    images = torch.randint(0, 255, (3, 3, 64, 96)).float()
    x = DroidNet.normalise(images)
    fmap = net.features(x)
    hidden, inp = net.context(x)
    assert fmap.shape == (3, 128, 8, 12) and hidden.shape == inp.shape == (3, 128, 8, 12)
    assert hidden.abs().max() <= 1 and inp.min() >= 0
    ii, jj = torch.tensor([2, 0, 2, 1]), torch.tensor([1, 1, 0, 0])
    corr = CorrPyramid(fmap[ii], fmap[jj])(torch.rand(4, 8, 12, 2) * 8)
    with torch.no_grad():
        h2, delta, weight, sources, eta, upmask = net.update(hidden[ii], inp[ii], corr, torch.randn(4, 4, 8, 12), ii)
    assert h2.shape == (4, 128, 8, 12) and delta.shape == weight.shape == (4, 8, 12, 2)
    assert ((weight > 0) & (weight < 1)).all()
    assert sources.tolist() == [0, 1, 2] and eta.shape == (3, 8, 12) and upmask.shape == (3, 576, 8, 12)
    assert (eta > 0).all()
    # eta for source 2 comes from the mean over its two edges: permuting those edges changes nothing
    perm = torch.tensor([2, 1, 0, 3])
    motion = torch.randn(4, 4, 8, 12)
    with torch.no_grad():
        out = net.update(hidden[ii][perm], inp[ii][perm], corr[perm], motion[perm], ii[perm])
        ref = net.update(hidden[ii], inp[ii], corr, motion, ii)
    assert torch.allclose(out[4], ref[4], atol=1e-6)


def test_load_droid_reads_the_file_and_names_it_when_missing(tmp_path):
    from tram_engine.camera.droid.stage import load_droid

    state = state_dict_from_manifest("droid")
    path = write_checkpoint(tmp_path / "droid.pth", state, None)
    net = load_droid(path)
    assert not net.training and torch.equal(net.cnet.conv2.weight, state["module.cnet.conv2.weight"])
    assert net.update.weight[2].weight.shape == (2, 128, 3, 3)
    with pytest.raises(CheckpointError, match="nothing.pth"):
        load_droid(tmp_path / "nothing.pth")
