"""Depth Anything V2 metric small behind the depth interface: layout as in the official code (no
real-file manifest exists here), the published parameter count, the position-embedding resize,
the official input sizing, a tiny end-to-end run and the strict loader."""

import math

import numpy as np
import pytest
import torch

from helpers.checkpoints import cheap_tensor
from tram_engine.depth.depth_anything import (DAConfig, DepthAnythingBackend, DepthAnythingV2Metric, DinoV2,
                                              depth_anything_spec, load_depth_anything, net_input_size)
from tram_engine.depth.backends import open_depth_backend
from tram_engine.models.checkpoint import CheckpointError, build_on_meta, check_state_dict, module_shapes


def test_layout_and_published_size():
    shapes = module_shapes(build_on_meta(DepthAnythingV2Metric))
    expect = {
        "pretrained.cls_token": (1, 1, 384), "pretrained.pos_embed": (1, 1370, 384),
        "pretrained.mask_token": (1, 384), "pretrained.patch_embed.proj.weight": (384, 3, 14, 14),
        "pretrained.blocks.11.attn.qkv.bias": (1152,), "pretrained.blocks.11.ls2.gamma": (384,),
        "pretrained.blocks.0.mlp.fc1.weight": (1536, 384), "pretrained.norm.weight": (384,),
        "depth_head.projects.0.weight": (48, 384, 1, 1), "depth_head.projects.3.weight": (384, 384, 1, 1),
        "depth_head.resize_layers.0.weight": (48, 48, 4, 4), "depth_head.resize_layers.1.weight": (96, 96, 2, 2),
        "depth_head.resize_layers.3.weight": (384, 384, 3, 3), "depth_head.scratch.layer4_rn.weight": (64, 384, 3, 3),
        "depth_head.scratch.refinenet1.resConfUnit2.conv1.weight": (64, 64, 3, 3),
        "depth_head.scratch.output_conv1.weight": (32, 64, 3, 3),
        "depth_head.scratch.output_conv2.0.weight": (32, 32, 3, 3),
        "depth_head.scratch.output_conv2.2.weight": (1, 32, 1, 1),
    }
    assert {k: shapes[k] for k in expect} == expect
    assert "depth_head.scratch.layer1_rn.bias" not in shapes
    # ViT: 5 + 14 per block + final norm; head: projects, resizes, layerN_rn, 4 fusions of 10, outputs
    assert len(shapes) == 5 + 12 * 14 + 2 + 8 + 6 + 4 + 4 * 10 + 2 + 4
    with torch.device("meta"):
        model = DepthAnythingV2Metric()
        depth = model(torch.empty(1, 3, 518, 924))            # TRAM's 584x328 keyframe, official sizing
    assert round(sum(p.numel() for p in model.parameters()) / 1e6, 1) == 24.8   # the model card's "24.8M"
    assert tuple(depth.shape) == (1, 518, 924)


def bicubic_scale(img: np.ndarray, sy: float, sx: float) -> np.ndarray:
    """(C,H,W) bicubic (Keys a = -0.75, edge clamp) with output floor(H*sy) x floor(W*sx) and the
    source coordinate (o + 0.5) / s - 0.5 from the scale factor itself."""
    def weights(t):
        a = -0.75
        t = abs(t)
        return (a + 2) * t ** 3 - (a + 3) * t ** 2 + 1 if t <= 1 else (a * t ** 3 - 5 * a * t ** 2 + 8 * a * t - 4 * a
                                                                       if t < 2 else 0.0)
    C, H, W = img.shape
    oh, ow = int(math.floor(H * sy)), int(math.floor(W * sx))
    out = np.zeros((C, oh, ow))
    for i in range(oh):
        y = (i + 0.5) / sy - 0.5
        y0 = math.floor(y)
        for j in range(ow):
            x = (j + 0.5) / sx - 0.5
            x0 = math.floor(x)
            for m in range(-1, 3):
                for n in range(-1, 3):
                    w = weights(y - (y0 + m)) * weights(x - (x0 + n))
                    out[:, i, j] += w * img[:, min(max(y0 + m, 0), H - 1), min(max(x0 + n, 0), W - 1)]
    return out


def test_position_embedding_resize():
    cfg = DAConfig.tiny()
    vit = DinoV2(cfg)
    vit.pos_embed.data = torch.randn(vit.pos_embed.shape, generator=torch.Generator().manual_seed(0))
    assert vit.position_embedding(4, 4) is vit.pos_embed            # the learned grid: unchanged
    got = vit.position_embedding(3, 6)[0].detach().numpy()
    grid = vit.pos_embed[0, 1:].detach().numpy().reshape(4, 4, -1).transpose(2, 0, 1)
    ref = bicubic_scale(grid, 3.1 / 4, 6.1 / 4)
    assert got.shape == (1 + 18, cfg.embed_dim)
    np.testing.assert_allclose(got[0], vit.pos_embed[0, 0].detach().numpy())
    np.testing.assert_allclose(got[1:], ref.reshape(cfg.embed_dim, -1).T, atol=1e-5)


def test_official_input_size():
    assert net_input_size(328, 584, 518) == (518, 924)       # TRAM's SLAM size: 37 x 66 patches
    assert net_input_size(480, 640, 518) == (518, 686)
    assert net_input_size(600, 500, 518) == (616, 518)


def tiny_backend(**kwargs):
    torch.manual_seed(0)
    model = DepthAnythingV2Metric(DAConfig.tiny())
    gen = torch.Generator().manual_seed(1)
    for p in model.parameters():
        p.data = torch.randn(p.shape, generator=gen) * 0.2
    return DepthAnythingBackend(model, **kwargs)


def test_tiny_end_to_end_in_metres():
    backend = tiny_backend()
    assert backend.valid_range == (0.0, 20.0)
    images = np.random.default_rng(2).integers(0, 256, size=(2, 30, 50, 3), dtype=np.uint8)
    depth = backend.predict(images)
    assert depth.shape == (2, 30, 50) and depth.dtype == np.float32
    assert (depth > 0).all() and (depth < 20.0).all() and depth.std() > 1e-3
    one = backend.predict(images[1:])
    np.testing.assert_allclose(one[0], depth[1], atol=1e-5)
    bf16 = tiny_backend(bf16=True).predict(images)
    assert 0 < np.median(np.abs(bf16 / depth - 1)) < 0.02


def test_strict_loader(tmp_path):
    cfg = DAConfig.tiny()
    source = tiny_backend().model
    path = tmp_path / "da.pth"
    torch.save(source.state_dict(), path)                    # the released files: a flat state_dict
    loaded = load_depth_anything(path, cfg=cfg)
    x = torch.randn(1, 3, 56, 70, generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        assert torch.equal(loaded(x), source(x))
    state = source.state_dict()
    del state["depth_head.projects.2.bias"]
    torch.save(state, tmp_path / "short.pth")
    with pytest.raises(CheckpointError, match=r"short\.pth(.*\n)*.*depth_head\.projects\.2\.bias"):
        load_depth_anything(tmp_path / "short.pth", cfg=cfg)
    full = {k: torch.zeros(v) for k, v in module_shapes(build_on_meta(DepthAnythingV2Metric)).items()
            if "blocks" not in k}
    report = check_state_dict(depth_anything_spec(), full)
    assert not report.ok and len(report.missing) == 12 * 14 and not report.unexpected
    with pytest.raises(ValueError, match="variant"):
        DepthAnythingBackend.from_checkpoint(path, variant="nyu")


def test_open_by_name_from_the_models_folder(tmp_path):
    """The full-size small model from a file of the official layout (cheap expanded storages)."""
    gen = torch.Generator().manual_seed(0)
    state = {k: cheap_tensor(v, torch.float32, gen)
             for k, v in module_shapes(build_on_meta(DepthAnythingV2Metric)).items()}
    torch.save(state, tmp_path / "depth_anything_v2_metric_vkitti_vits.pth")
    backend = open_depth_backend("depth-anything-outdoor", tmp_path)
    assert backend.name == "depth-anything-v2-metric-small" and backend.valid_range == (0.0, 80.0)
    assert torch.equal(backend.model.pretrained.pos_embed, state["pretrained.pos_embed"])
    with pytest.raises(ValueError, match=r"depth_anything_v2_metric_hypersim_vits\.pth at .*Hypersim-Small"):
        open_depth_backend("depth-anything-indoor", tmp_path)
    with pytest.raises(ValueError, match=r"ZoeD_M12_N\.pt at"):
        open_depth_backend("zoedepth", tmp_path)
    with pytest.raises(ValueError, match="unknown depth model 'midas'.*zoedepth"):
        open_depth_backend("midas", tmp_path)
