"""ZoeD_N inference as TRAM runs it: stretch to the SLAM size, reflect padding, the network's own
resize, bicubic back, crop, flip averaging; keyframes only, batched; bf16 autocast on CPU."""

import cv2
import numpy as np
import pytest
import torch
import torch.nn.functional as F

from tram_engine.depth import DepthBackend, keyframe_depth_maps
from tram_engine.depth.zoedepth import ZoeConfig, ZoeDepthBackend, ZoeDepthN, infer, net_input_size, pad_sizes


def tiny_model(seed=0, std=0.15):
    torch.manual_seed(seed)
    model = ZoeDepthN(ZoeConfig.tiny()).eval()
    gen = torch.Generator().manual_seed(seed)
    for name, p in model.named_parameters():
        if "gamma" not in name:             # keep layer scale small, as trained BEiTs have it
            p.data = torch.randn(p.shape, generator=gen) * std
    return model


def test_sizes_at_the_slam_resolution():
    """584x328 (TRAM's DROID size for 16:9): pads of 38 rows and 51 columns, 404x686 padded, which
    the keep-aspect resize brings to 384x640 (24x40 patches)."""
    assert pad_sizes(328, 584) == (38, 51)
    assert net_input_size(328 + 2 * 38, 584 + 2 * 51, ZoeConfig()) == (384, 640)
    assert net_input_size(480, 640, ZoeConfig()) == (384, 512)          # NYU-sized input: the trained size
    assert net_input_size(384, 512, ZoeConfig()) == (384, 512)


class Probe(torch.nn.Module):
    """Not a depth model: returns its input's first channel, optionally at half size, and keeps the
    batch it saw, to check the padding, cropping and flipping around the network."""

    def __init__(self, half=False):
        super().__init__()
        self.half, self.seen = half, None

    def forward(self, x):
        self.seen = x
        out = x[:, :1]
        return F.avg_pool2d(out, 2) if self.half else out


def test_reflect_padding_crop_and_flip_batch():
    x = torch.rand(2, 3, 30, 44, generator=torch.Generator().manual_seed(3))
    probe = Probe()
    out = infer(probe, x)
    ph, pw = pad_sizes(30, 44)
    seen = probe.seen
    assert seen.shape == (4, 3, 30 + 2 * ph, 44 + 2 * pw)               # image and its mirror in one batch
    torch.testing.assert_close(seen[:2, :, ph:ph + 30, pw:pw + 44], x)
    torch.testing.assert_close(seen[2:, :, ph:ph + 30, pw:pw + 44], x.flip(3))
    for i in range(1, ph + 1):                                          # reflection excludes the edge row
        torch.testing.assert_close(seen[:2, :, ph - i, pw:pw + 44], x[:, :, i])
    torch.testing.assert_close(out, x[:, :1])                           # exact crop, flip undone
    smooth = torch.linspace(0, 1, 44).expand(1, 3, 30, 44).contiguous()
    back = infer(Probe(half=True), smooth)                              # network at another size
    assert back.shape == (1, 1, 30, 44)
    assert (back - smooth[:, :1]).abs().max() < 0.02                    # bicubic back to the input grid


def test_tiny_network_end_to_end():
    model = tiny_model()
    x = torch.rand(3, 3, 41, 67, generator=torch.Generator().manual_seed(4))
    with torch.no_grad():
        depth = infer(model, x)
        mirrored = infer(model, x.flip(3))
        single = infer(model, x[1:2])
    assert depth.shape == (3, 1, 41, 67) and torch.isfinite(depth).all() and (depth > 0).all()
    assert depth.std() > 1e-3                                           # a real map, not a constant
    torch.testing.assert_close(mirrored, depth.flip(3), atol=1e-5, rtol=1e-5)  # flip averaging is symmetric
    torch.testing.assert_close(single, depth[1:2], atol=1e-5, rtol=1e-5)       # batching changes nothing


def test_backend_contract_and_errors():
    backend = ZoeDepthBackend(tiny_model())
    assert backend.valid_range == (1e-3, 10.0)
    images = np.random.default_rng(0).integers(0, 256, size=(2, 36, 52, 3), dtype=np.uint8)
    depth = backend.predict(images)
    assert depth.shape == (2, 36, 52) and depth.dtype == np.float32 and (depth > 0).all()
    with pytest.raises(ValueError, match="uint8"):
        backend.predict(images.astype(np.float32))
    with pytest.raises(ValueError, match=r"\(N,H,W,3\)"):
        backend.predict(images[0])


def test_bf16_autocast_close_to_fp32():
    model = tiny_model(seed=1)
    images = np.random.default_rng(1).integers(0, 256, size=(2, 48, 80, 3), dtype=np.uint8)
    fp32 = ZoeDepthBackend(model).predict(images)
    bf16 = ZoeDepthBackend(model, bf16=True).predict(images)
    rel = np.abs(bf16 / fp32 - 1)
    assert rel.max() > 0                                                # autocast did run in bf16
    assert np.median(rel) < 0.01 and rel.max() < 0.05


class ColourDepth(DepthBackend):
    """Test backend: depth = 1 + red/255, so the keyframe helper's colour order and resize show."""

    name = "colour"

    def __init__(self):
        self.batches = []

    def predict(self, images, frame_ids=None):
        self.batches.append(list(frame_ids))
        return 1.0 + images[..., 0].astype(np.float32) / 255.0


def test_keyframes_only_batched_and_stretched():
    rng = np.random.default_rng(5)
    frames = [rng.integers(0, 256, size=(90, 160, 3), dtype=np.uint8) for _ in range(12)]   # BGR
    backend = ColourDepth()
    stream = ((10 + i, img) for i, img in enumerate(frames))          # as the video reader yields them
    maps = keyframe_depth_maps(backend, stream, [12, 14, 17, 19, 21], size=(64, 48), batch_size=2)
    assert backend.batches == [[12, 14], [17, 19], [21]]
    assert sorted(maps) == [12, 14, 17, 19, 21]
    for k, d in maps.items():
        expect = 1.0 + cv2.resize(frames[k - 10], (64, 48), interpolation=cv2.INTER_LINEAR)[..., 2] / 255.0
        np.testing.assert_allclose(d, expect, atol=1e-6)
    with pytest.raises(ValueError, match="batch_size"):
        keyframe_depth_maps(backend, enumerate(frames), [10], size=(64, 48), batch_size=0)
    with pytest.raises(ValueError, match=r"keyframes \[30\] are not among"):
        keyframe_depth_maps(backend, enumerate(frames), [3, 30], size=(64, 48))
