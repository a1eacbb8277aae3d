"""Depth Anything V2 metric, small (ViT-S/14 DINOv2 + DPT head; Apache-2.0 weights):
`depth_anything_v2_metric_hypersim_vits.pth` (indoor, max depth 20 m) or
`depth_anything_v2_metric_vkitti_vits.pth` (outdoor, 80 m).

A second depth backend where ZoeD_N (NYU, <= 10 m) is out of its range: outdoor and large
scenes, and about five times less compute per keyframe. Module names follow the official
metric_depth code (DepthAnythingV2: `pretrained`, `depth_head`); the released files are flat
state_dicts loaded strictly. No manifest of a real file exists here, so the names are as read from
that code, not checked against a file.

Inference as the official `infer_image`: RGB / 255, bicubic (OpenCV) resize so the shorter side
reaches 518 in multiples of 14 (aspect kept), ImageNet normalisation, sigmoid * max depth,
bilinear (align_corners=True) back to the input size. No padding or flip averaging.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..models.checkpoint import CheckpointSpec, load_module, read_checkpoint, register_checkpoint, state_dict_entry
from ..models.layers import Mlp, ViTAttention
from .base import DepthBackend, check_images, float32_region
from .beit import PatchEmbed
from .dpt import FusionBlock

MEAN = np.array([0.485, 0.456, 0.406])
STD = np.array([0.229, 0.224, 0.225])
MAX_DEPTH = {"hypersim": 20.0, "vkitti": 80.0}


@dataclass(frozen=True)
class DAConfig:
    embed_dim: int = 384
    depth: int = 12
    heads: int = 6
    patch: int = 14
    grid: int = 37                       # 518 / 14: the learned position embedding's grid
    layers: tuple = (2, 5, 8, 11)
    features: int = 64
    out_channels: tuple = (48, 96, 192, 384)
    max_depth: float = 20.0
    input_size: int = 518

    @classmethod
    def tiny(cls) -> DAConfig:
        return cls(embed_dim=24, depth=4, heads=2, grid=4, layers=(0, 1, 2, 3), features=8,
                   out_channels=(4, 8, 12, 16), input_size=56)


def net_input_size(h: int, w: int, size: int, multiple: int = 14) -> tuple[int, int]:
    """The official 'lower_bound' keep-aspect resize: the shorter side reaches `size`, each side
    rounded to a multiple of 14 (up when rounding would go below `size`)."""
    scale = max(size / h, size / w)

    def fit(x):
        y = int(np.round(x / multiple) * multiple)
        return int(np.ceil(x / multiple) * multiple) if y < size else y

    return fit(scale * h), fit(scale * w)


class LayerScale(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.gamma = nn.Parameter(torch.ones(dim))

    def forward(self, x):
        return x * self.gamma


class Block(nn.Module):
    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=1e-6)
        self.attn = ViTAttention(dim, heads)
        self.ls1 = LayerScale(dim)
        self.norm2 = nn.LayerNorm(dim, eps=1e-6)
        self.mlp = Mlp(dim, 4 * dim)
        self.ls2 = LayerScale(dim)

    def forward(self, x):
        x = x + self.ls1(self.attn(self.norm1(x)))
        return x + self.ls2(self.mlp(self.norm2(x)))


class DinoV2(nn.Module):
    """DINOv2 ViT with learned absolute position embedding, resized bicubically (with DINOv2's
    +0.1 scale offset) to the input's patch grid; no register tokens."""

    def __init__(self, cfg: DAConfig):
        super().__init__()
        self.cfg = cfg
        d = cfg.embed_dim
        self.patch_embed = PatchEmbed(cfg)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, d))
        self.pos_embed = nn.Parameter(torch.zeros(1, cfg.grid * cfg.grid + 1, d))
        self.mask_token = nn.Parameter(torch.zeros(1, d))       # training only; stored in the file
        self.blocks = nn.ModuleList(Block(d, cfg.heads) for _ in range(cfg.depth))
        self.norm = nn.LayerNorm(d, eps=1e-6)

    def position_embedding(self, gh: int, gw: int) -> torch.Tensor:
        g = self.cfg.grid
        if (gh, gw) == (g, g):
            return self.pos_embed
        pos = self.pos_embed.float()
        grid = pos[:, 1:].reshape(1, g, g, -1).permute(0, 3, 1, 2)
        grid = F.interpolate(grid, scale_factor=((gh + 0.1) / g, (gw + 0.1) / g), mode="bicubic",
                             align_corners=False)
        return torch.cat([pos[:, :1], grid.flatten(2).transpose(1, 2)], dim=1).to(self.pos_embed.dtype)

    def intermediate(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Normalised patch tokens (B, N, C) after each of cfg.layers."""
        gh, gw = x.shape[2] // self.cfg.patch, x.shape[3] // self.cfg.patch
        x = self.patch_embed(x)
        x = torch.cat([self.cls_token.expand(x.shape[0], -1, -1).to(x.dtype), x], dim=1)
        x = x + self.position_embedding(gh, gw).to(x.dtype)
        taps = []
        for i, block in enumerate(self.blocks[:max(self.cfg.layers) + 1]):
            x = block(x)
            if i in self.cfg.layers:
                taps.append(self.norm(x)[:, 1:])
        return taps


class Scratch(nn.Module):
    def __init__(self, cfg: DAConfig):
        super().__init__()
        f = cfg.features
        for i, c in enumerate(cfg.out_channels, start=1):
            self.add_module(f"layer{i}_rn", nn.Conv2d(c, f, 3, padding=1, bias=False))
        for i in range(1, 5):
            self.add_module(f"refinenet{i}", FusionBlock(f))
        self.output_conv1 = nn.Conv2d(f, f // 2, 3, padding=1)
        self.output_conv2 = nn.Sequential(nn.Conv2d(f // 2, 32, 3, padding=1), nn.ReLU(), nn.Conv2d(32, 1, 1),
                                          nn.Sigmoid())


class DPTHead(nn.Module):
    def __init__(self, cfg: DAConfig):
        super().__init__()
        c = cfg.out_channels
        self.projects = nn.ModuleList(nn.Conv2d(cfg.embed_dim, o, 1) for o in c)
        self.resize_layers = nn.ModuleList([nn.ConvTranspose2d(c[0], c[0], 4, stride=4),
                                            nn.ConvTranspose2d(c[1], c[1], 2, stride=2), nn.Identity(),
                                            nn.Conv2d(c[3], c[3], 3, stride=2, padding=1)])
        self.scratch = Scratch(cfg)

    def forward(self, tokens: list[torch.Tensor], gh: int, gw: int, patch: int) -> torch.Tensor:
        s = self.scratch
        levels = []
        for t, project, resize in zip(tokens, self.projects, self.resize_layers):
            levels.append(resize(project(t.transpose(1, 2).reshape(t.shape[0], t.shape[2], gh, gw))))
        r1, r2, r3, r4 = s.layer1_rn(levels[0]), s.layer2_rn(levels[1]), s.layer3_rn(levels[2]), s.layer4_rn(levels[3])
        p = s.refinenet4(r4, size=r3.shape[2:])
        p = s.refinenet3(p, r3, size=r2.shape[2:])
        p = s.refinenet2(p, r2, size=r1.shape[2:])
        p = s.refinenet1(p, r1)
        out = F.interpolate(s.output_conv1(p), (gh * patch, gw * patch), mode="bilinear", align_corners=True)
        # last convs and sigmoid in float32 under bf16 autocast: the output is metres / max depth
        with float32_region(out.device.type):
            return s.output_conv2(out.float())


class DepthAnythingV2Metric(nn.Module):
    """forward(x): ImageNet-normalised (B,3,H,W), H and W multiples of 14 -> (B,H,W) metres."""

    def __init__(self, cfg: DAConfig | None = None):
        super().__init__()
        self.cfg = cfg or DAConfig()
        self.pretrained = DinoV2(self.cfg)
        self.depth_head = DPTHead(self.cfg)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        p = self.cfg.patch
        gh, gw = x.shape[2] // p, x.shape[3] // p
        return self.depth_head(self.pretrained.intermediate(x), gh, gw, p)[:, 0] * self.cfg.max_depth


def prepare_state_dict(obj: object, source: str = "checkpoint") -> dict:
    """The released files are flat state_dicts; a training save's 'model' entry and a DDP 'module.'
    prefix are accepted too."""
    entry = "model" if isinstance(obj, Mapping) and "model" in obj else None
    state = state_dict_entry(obj, entry, source)
    return {(k[len("module."):] if k.startswith("module.") else k): v for k, v in state.items()}


@register_checkpoint("depth-anything-v2-metric-small")
def depth_anything_spec() -> CheckpointSpec:
    return CheckpointSpec(name="depth-anything-v2-metric-small", build=DepthAnythingV2Metric,
                          prepare=prepare_state_dict,
                          description="Depth Anything V2 metric ViT-S (hypersim 20 m / vkitti 80 m)")


def load_depth_anything(path: str | Path, device: str | torch.device = "cpu", max_depth: float = 20.0,
                        cfg: DAConfig | None = None) -> DepthAnythingV2Metric:
    cfg = cfg or DAConfig(max_depth=max_depth)
    return load_module(lambda: DepthAnythingV2Metric(cfg), depth_anything_spec(), read_checkpoint(path), str(path),
                       device)


class DepthAnythingBackend(DepthBackend):
    name = "depth-anything-v2-metric-small"

    def __init__(self, model: DepthAnythingV2Metric, device: str | torch.device = "cpu", bf16: bool = False):
        self.model = model.to(device).eval()
        self.device = torch.device(device)
        self.bf16 = bf16
        self.valid_range = (0.0, model.cfg.max_depth)

    @classmethod
    def from_checkpoint(cls, path: str | Path, variant: str = "hypersim", device: str = "cpu",
                        **kwargs) -> DepthAnythingBackend:
        if variant not in MAX_DEPTH:
            raise ValueError(f"unknown Depth Anything V2 metric variant {variant!r} (hypersim or vkitti)")
        return cls(load_depth_anything(path, device, MAX_DEPTH[variant]), device=device, **kwargs)

    def _prepare(self, image: np.ndarray) -> np.ndarray:
        h, w = image.shape[:2]
        nh, nw = net_input_size(h, w, self.model.cfg.input_size, self.model.cfg.patch)
        x = cv2.resize(image.astype(np.float64) / 255.0, (nw, nh), interpolation=cv2.INTER_CUBIC)
        return ((x - MEAN) / STD).transpose(2, 0, 1).astype(np.float32)

    @torch.inference_mode()
    def predict(self, images, frame_ids=None) -> np.ndarray:
        images = check_images(images)
        H, W = images.shape[1:3]
        x = torch.from_numpy(np.stack([self._prepare(img) for img in images])).to(self.device)
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.bf16):
            depth = self.model(x)
        depth = F.interpolate(depth.float()[:, None], (H, W), mode="bilinear", align_corners=True)
        return depth[:, 0].cpu().numpy()

