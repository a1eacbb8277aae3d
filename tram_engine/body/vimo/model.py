"""VIMO (TRAM's video body model): ViT-H features, space-time and motion transformers, SMPL head.

The model is split where the cost is: `features` (the ViT, ~95% of the compute) runs once per
frame; `temporal` (space-time module, head, motion module) runs per 16-frame window on cached
features. TRAM's own inference runs the ViT on all 16 crops of every stride-1 window.
"""

from __future__ import annotations

from contextlib import nullcontext
from dataclasses import dataclass

import torch
from torch import nn

from .layers import SmplHead, TemporalTransformer, ViT


@dataclass(frozen=True)
class VimoConfig:
    image_size: tuple = (256, 192)      # what the backbone sees (H, W); crops are square, H x H
    vit_dim: int = 1280
    vit_depth: int = 32
    vit_heads: int = 16
    st_hidden: int = 512
    st_layers: int = 6
    motion_hidden: int = 384
    motion_layers: int = 6
    temporal_heads: int = 4
    temporal_feedforward: int = 1024
    head_dim: int = 1024
    head_depth: int = 6
    head_heads: int = 8
    head_head_dim: int = 64
    head_mlp: int = 1024
    seq_len: int = 16

    @property
    def grid(self) -> tuple[int, int]:
        # 16-px patches with 2 px of padding: floor((n + 4 - 16) / 16) + 1 = n // 16 for n = 256, 192
        return ((self.image_size[0] + 4 - 16) // 16 + 1, (self.image_size[1] + 4 - 16) // 16 + 1)


PAPER = VimoConfig()
# Small enough for exact numerical tests; same structure and code paths.
TINY = VimoConfig(image_size=(64, 48), vit_dim=32, vit_depth=2, vit_heads=2, st_hidden=16, st_layers=2,
                  motion_hidden=16, motion_layers=2, temporal_heads=2, temporal_feedforward=24, head_dim=24,
                  head_depth=2, head_heads=2, head_head_dim=8, head_mlp=24)


def rot6d_to_matrix(x: torch.Tensor) -> torch.Tensor:
    """HMR2's 6D convention: the two 3-vectors x[0:3], x[3:6] Gram-Schmidt into the first two columns."""
    x = x.reshape(*x.shape[:-1], 2, 3)
    b1 = nn.functional.normalize(x[..., 0, :], dim=-1)
    a2 = x[..., 1, :]
    b2 = nn.functional.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1)
    return torch.stack([b1, b2, torch.linalg.cross(b1, b2)], dim=-1)


class VIMO(nn.Module):
    def __init__(self, config: VimoConfig = PAPER):
        super().__init__()
        c = config
        self.config = c
        self.backbone = ViT(c.image_size, c.vit_dim, c.vit_depth, c.vit_heads)
        self.st_module = TemporalTransformer(c.vit_dim + 3, c.vit_dim, c.st_hidden, c.st_layers, c.temporal_heads,
                                             c.temporal_feedforward, residual=True)
        self.motion_module = TemporalTransformer(144 + 3, 144, c.motion_hidden, c.motion_layers, c.temporal_heads,
                                                 c.temporal_feedforward, residual=False)
        self.smpl_head = SmplHead(c.vit_dim, c.head_dim, c.head_depth, c.head_heads, c.head_head_dim, c.head_mlp)

    def features(self, crops: torch.Tensor, precision: str = "fp32") -> torch.Tensor:
        """(N,3,S,S) normalised square crops -> (N,C,h,w); the backbone sees the central columns."""
        S, W = crops.shape[-1], self.config.image_size[1]
        left = (S - W) // 2
        with _autocast(crops.device, precision):
            out = self.backbone(crops[..., left:left + W])
        return out.float()

    def temporal(self, features: torch.Tensor, bbox_info: torch.Tensor) -> dict:
        """features (B,T,C,h,w), bbox_info (B,T,3) -> per-frame SMPL outputs (B,T,...)."""
        B, T, C, h, w = features.shape
        tokens = torch.cat([features, bbox_info[..., None, None].expand(B, T, 3, h, w)], dim=2)
        tokens = tokens.permute(0, 3, 4, 1, 2).reshape(B * h * w, T, C + 3)   # a sequence per grid cell
        tokens = self.st_module(tokens).reshape(B, h, w, T, C).permute(0, 3, 4, 1, 2)
        pose6d, betas, cam = self.smpl_head(tokens.reshape(B * T, C, h, w))
        pose6d = self.motion_module(torch.cat([pose6d.reshape(B, T, 144), bbox_info], dim=-1))
        return {"pose6d": pose6d, "rotmat": rot6d_to_matrix(pose6d.reshape(B, T, 24, 6)),
                "betas": betas.reshape(B, T, -1), "cam": cam.reshape(B, T, 3)}

    def forward(self, crops: torch.Tensor, bbox_info: torch.Tensor, precision: str = "fp32") -> dict:
        """crops (B,T,3,S,S), bbox_info (B,T,3): TRAM's forward on clips of T frames."""
        B, T = crops.shape[:2]
        feats = self.features(crops.flatten(0, 1), precision)
        return self.temporal(feats.reshape(B, T, *feats.shape[1:]), bbox_info)


PRECISIONS = {"fp32": None, "bf16": torch.bfloat16, "fp16": torch.float16}


def _autocast(device: torch.device, precision: str):
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, not {precision!r}")
    if PRECISIONS[precision] is None:
        return nullcontext()
    return torch.autocast(device_type=device.type, dtype=PRECISIONS[precision])
