"""Transformer pieces that several paper models share under the same parameter names
(`qkv`/`proj`, `fc1`/`fc2`): VIMO's ViT-H and Depth Anything's DINOv2."""

from __future__ import annotations

import torch.nn.functional as F
from torch import nn


class ViTAttention(nn.Module):
    """Multi-head self-attention with one fused qkv projection (biases on)."""

    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x):
        B, N, C = x.shape
        q, k, v = self.qkv(x).reshape(B, N, 3, self.heads, C // self.heads).permute(2, 0, 3, 1, 4)
        return self.proj(F.scaled_dot_product_attention(q, k, v).transpose(1, 2).reshape(B, N, C))


class Mlp(nn.Module):
    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x):
        return self.fc2(F.gelu(self.fc1(x)))
