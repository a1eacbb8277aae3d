"""BEiT-L/16 backbone with MiDaS's readout/reassemble layers, in the parameter layout of the
released ZoeD_N checkpoint (timm 0.6.x `beit_large_patch16_384` under MiDaS's `pretrained`).

Like MiDaS, the attention runs at any multiple-of-16 input size: the relative position bias table,
learned for a 24x24 patch grid, is bilinearly resized to the actual grid, and the index table is
rebuilt for it. The stored `relative_position_index` buffer is kept only so the file's keys match.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from ..models.layers import Mlp


@dataclass(frozen=True)
class BeitConfig:
    embed_dim: int = 1024
    depth: int = 24
    heads: int = 16
    mlp_ratio: float = 4.0
    patch: int = 16
    grid: int = 24                       # patch grid the position tables were learned for (384 / 16)
    num_classes: int = 1000              # ImageNet head: stored in the file, unused for depth
    hooks: tuple = (5, 11, 17, 23)       # blocks whose outputs feed the four DPT levels
    features: tuple = (256, 512, 1024, 1024)


def relative_position_index(gh: int, gw: int) -> torch.Tensor:
    """(gh*gw+1)^2 indices into a ((2gh-1)(2gw-1)+3)-row table, timm's BEiT convention: patch pairs
    index (dy + gh-1)(2gw-1) + (dx + gw-1); the last three rows are cls->patch, patch->cls, cls->cls."""
    ys, xs = torch.meshgrid(torch.arange(gh), torch.arange(gw), indexing="ij")
    ys, xs = ys.reshape(-1), xs.reshape(-1)
    pairs = (ys[:, None] - ys[None, :] + gh - 1) * (2 * gw - 1) + (xs[:, None] - xs[None, :] + gw - 1)
    rows = (2 * gh - 1) * (2 * gw - 1)
    index = torch.empty(gh * gw + 1, gh * gw + 1, dtype=torch.int64)
    index[1:, 1:] = pairs
    index[0, :] = rows
    index[:, 0] = rows + 1
    index[0, 0] = rows + 2
    return index


class Attention(nn.Module):
    def __init__(self, dim: int, heads: int, grid: int):
        super().__init__()
        self.heads = heads
        self.grid = grid
        self.qkv = nn.Linear(dim, 3 * dim, bias=False)
        self.q_bias = nn.Parameter(torch.zeros(dim))
        self.v_bias = nn.Parameter(torch.zeros(dim))     # keys have no bias (BEiT)
        self.relative_position_bias_table = nn.Parameter(torch.zeros((2 * grid - 1) ** 2 + 3, heads))
        self.register_buffer("relative_position_index", relative_position_index(grid, grid))
        self.proj = nn.Linear(dim, dim)
        self._index_cache: dict[tuple[int, int], torch.Tensor] = {}

    def position_bias(self, gh: int, gw: int) -> torch.Tensor:
        """(heads, N, N) additive attention bias for a gh x gw patch grid plus the cls token."""
        table = self.relative_position_bias_table
        side = 2 * self.grid - 1
        pairs = table[:side * side]
        if (gh, gw) != (self.grid, self.grid):
            grid = pairs.reshape(1, side, side, -1).permute(0, 3, 1, 2)
            grid = F.interpolate(grid, size=(2 * gh - 1, 2 * gw - 1), mode="bilinear", align_corners=False)
            pairs = grid.permute(0, 2, 3, 1).reshape((2 * gh - 1) * (2 * gw - 1), -1)
        table = torch.cat([pairs, table[side * side:]])
        index = self._index_cache.get((gh, gw))
        if index is None or index.device != table.device:
            with torch.inference_mode(False):   # a normal tensor, usable later with autograd on
                index = self._index_cache[(gh, gw)] = relative_position_index(gh, gw).to(table.device)
        n = gh * gw + 1
        return table[index.reshape(-1)].reshape(n, n, -1).permute(2, 0, 1)

    def forward(self, x: torch.Tensor, grid: tuple[int, int]) -> torch.Tensor:
        B, N, C = x.shape
        bias = torch.cat([self.q_bias, torch.zeros_like(self.q_bias), self.v_bias])
        qkv = F.linear(x, self.qkv.weight, bias).reshape(B, N, 3, self.heads, C // self.heads)
        q, k, v = qkv.permute(2, 0, 3, 1, 4)
        mask = self.position_bias(*grid).unsqueeze(0).to(q.dtype)
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)
        return self.proj(out.transpose(1, 2).reshape(B, N, C))


class Block(nn.Module):
    def __init__(self, cfg: BeitConfig):
        super().__init__()
        d = cfg.embed_dim
        self.norm1 = nn.LayerNorm(d, eps=1e-6)
        self.attn = Attention(d, cfg.heads, cfg.grid)
        self.norm2 = nn.LayerNorm(d, eps=1e-6)
        self.mlp = Mlp(d, int(d * cfg.mlp_ratio))
        # layer scale (timm init_values 1e-5 for BEiT-L)
        self.gamma_1 = nn.Parameter(torch.full((d,), 1e-5))
        self.gamma_2 = nn.Parameter(torch.full((d,), 1e-5))

    def forward(self, x, grid):
        x = x + self.gamma_1 * self.attn(self.norm1(x), grid)
        return x + self.gamma_2 * self.mlp(self.norm2(x))


class PatchEmbed(nn.Module):
    def __init__(self, cfg: BeitConfig):
        super().__init__()
        self.proj = nn.Conv2d(3, cfg.embed_dim, cfg.patch, stride=cfg.patch)

    def forward(self, x):
        return self.proj(x).flatten(2).transpose(1, 2)


class Beit(nn.Module):
    """timm's BEiT with relative position bias per block, no absolute position embedding, mean-pooled
    classifier (fc_norm, head) that depth does not use."""

    def __init__(self, cfg: BeitConfig):
        super().__init__()
        self.cfg = cfg
        self.patch_embed = PatchEmbed(cfg)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, cfg.embed_dim))
        self.blocks = nn.ModuleList(Block(cfg) for _ in range(cfg.depth))
        self.fc_norm = nn.LayerNorm(cfg.embed_dim, eps=1e-6)
        self.head = nn.Linear(cfg.embed_dim, cfg.num_classes)

    def forward_hooks(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Token sequences (B, 1+N, C) after each hook block."""
        grid = (x.shape[2] // self.cfg.patch, x.shape[3] // self.cfg.patch)
        x = self.patch_embed(x)
        x = torch.cat([self.cls_token.expand(x.shape[0], -1, -1).to(x.dtype), x], dim=1)
        taps = []
        for i, block in enumerate(self.blocks[:max(self.cfg.hooks) + 1]):
            x = block(x, grid)
            if i in self.cfg.hooks:
                taps.append(x)
        return taps


class ProjectReadout(nn.Module):
    """MiDaS 'project' readout: each patch token concatenated with the cls token, then Linear+GELU."""

    def __init__(self, dim: int):
        super().__init__()
        self.project = nn.Sequential(nn.Linear(2 * dim, dim), nn.GELU())

    def forward(self, x):
        patches = x[:, 1:]
        return self.project(torch.cat([patches, x[:, :1].expand_as(patches)], dim=-1))


class Reassemble(nn.Module):
    """One MiDaS act_postprocess stage: readout (0), tokens to a grid, 1x1 conv (3), resample (4).
    Children are named as in the official Sequential, whose steps 1-2 (transpose, unflatten) hold
    no parameters and are done inline here."""

    def __init__(self, readout: nn.Module, conv: nn.Module, resample: nn.Module | None = None):
        super().__init__()
        self.add_module("0", readout)
        self.add_module("3", conv)
        if resample is not None:
            self.add_module("4", resample)

    def forward(self, tokens: torch.Tensor, gh: int, gw: int) -> torch.Tensor:
        y = self._modules["0"](tokens).transpose(1, 2)
        y = self._modules["3"](y.reshape(y.shape[0], y.shape[1], gh, gw))
        return self._modules["4"](y) if "4" in self._modules else y


class BeitBackbone(nn.Module):
    """MiDaS `pretrained`: the BEiT (`model`) and the four reassemble stages to 1/4, 1/8, 1/16, 1/32."""

    def __init__(self, cfg: BeitConfig):
        super().__init__()
        self.model = Beit(cfg)
        d, f = cfg.embed_dim, cfg.features
        self.act_postprocess1 = Reassemble(ProjectReadout(d), nn.Conv2d(d, f[0], 1),
                                           nn.ConvTranspose2d(f[0], f[0], 4, stride=4))
        self.act_postprocess2 = Reassemble(ProjectReadout(d), nn.Conv2d(d, f[1], 1),
                                           nn.ConvTranspose2d(f[1], f[1], 2, stride=2))
        self.act_postprocess3 = Reassemble(ProjectReadout(d), nn.Conv2d(d, f[2], 1))
        self.act_postprocess4 = Reassemble(ProjectReadout(d), nn.Conv2d(d, f[3], 1),
                                           nn.Conv2d(f[3], f[3], 3, stride=2, padding=1))

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        p = self.model.cfg.patch
        gh, gw = x.shape[2] // p, x.shape[3] // p
        post = (self.act_postprocess1, self.act_postprocess2, self.act_postprocess3, self.act_postprocess4)
        return [stage(tokens, gh, gw) for tokens, stage in zip(self.model.forward_hooks(x), post)]
