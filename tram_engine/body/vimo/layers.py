"""VIMO's building blocks, named so that the official state_dict loads as is.

backbone: the HMR2.0 ViT-H (pre-norm blocks, learned positional embedding whose slot 0 is added to
every patch). st_module / motion_module: TRAM's temporal transformers (PyTorch encoder layers,
sequence-first, sinusoidal positions). smpl_head: HMR2's one-token transformer decoder.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from ...models.layers import Mlp, ViTAttention


class PatchEmbed(nn.Module):
    def __init__(self, dim: int, patch: int = 16, padding: int = 2):
        super().__init__()
        self.proj = nn.Conv2d(3, dim, kernel_size=patch, stride=patch, padding=padding)

    def forward(self, x):
        x = self.proj(x)
        return x.flatten(2).transpose(1, 2), x.shape[-2:]


class ViTBlock(nn.Module):
    def __init__(self, dim: int, heads: int, mlp_ratio: int):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=1e-6)
        self.attn = ViTAttention(dim, heads)
        self.norm2 = nn.LayerNorm(dim, eps=1e-6)
        self.mlp = Mlp(dim, dim * mlp_ratio)

    def forward(self, x):
        x = x + self.attn(self.norm1(x))
        return x + self.mlp(self.norm2(x))


class ViT(nn.Module):
    """Image (B,3,H,W) -> feature map (B,dim,H/16,W/16)."""

    def __init__(self, image_size=(256, 192), dim=1280, depth=32, heads=16, mlp_ratio=4, patch=16):
        super().__init__()
        self.patch_embed = PatchEmbed(dim, patch)
        tokens = (image_size[0] // patch) * (image_size[1] // patch)
        self.pos_embed = nn.Parameter(torch.zeros(1, tokens + 1, dim))
        self.blocks = nn.ModuleList(ViTBlock(dim, heads, mlp_ratio) for _ in range(depth))
        self.last_norm = nn.LayerNorm(dim, eps=1e-6)
        nn.init.trunc_normal_(self.pos_embed, std=0.02)

    def forward(self, x):
        x, (h, w) = self.patch_embed(x)
        # the checkpoint keeps a class-token slot that is added to every patch position
        x = x + self.pos_embed[:, 1:] + self.pos_embed[:, :1]
        for block in self.blocks:
            x = block(x)
        x = self.last_norm(x)
        return x.transpose(1, 2).reshape(x.shape[0], -1, h, w)


class SinusoidalPositions(nn.Module):
    def __init__(self, dim: int, max_len: int = 100, dropout: float = 0.1):
        super().__init__()
        position = torch.arange(max_len, dtype=torch.float32)[:, None]
        freq = torch.exp(torch.arange(0, dim, 2, dtype=torch.float32) * (-math.log(10000.0) / dim))
        pe = torch.zeros(max_len, dim)
        pe[:, 0::2] = torch.sin(position * freq)
        pe[:, 1::2] = torch.cos(position * freq)
        self.register_buffer("pe", pe[:, None, :])
        self.dropout = nn.Dropout(dropout)

    def forward(self, x):            # x: (T,B,C)
        return self.dropout(x + self.pe[: x.shape[0]])


class TemporalTransformer(nn.Module):
    """(B,T,in_dim) -> (B,T,out_dim); `residual` adds the output to the first out_dim input channels."""

    def __init__(self, in_dim: int, out_dim: int, hidden: int, layers: int, heads: int = 4,
                 feedforward: int = 1024, residual: bool = False, max_len: int = 100):
        super().__init__()
        self.residual = residual
        self.out_dim = out_dim
        self.l1 = nn.Linear(in_dim, hidden)
        self.l2 = nn.Linear(hidden, out_dim)
        self.pos_embedding = SinusoidalPositions(hidden, max_len)
        layer = nn.TransformerEncoderLayer(hidden, heads, dim_feedforward=feedforward, dropout=0.1,
                                           activation="gelu")
        self.trans = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)
        nn.init.xavier_uniform_(self.l1.weight, gain=0.01)
        nn.init.xavier_uniform_(self.l2.weight, gain=0.01)

    def forward(self, x):
        x = x.transpose(0, 1)
        h = self.l2(self.trans(self.pos_embedding(self.l1(x))))
        out = x[..., : self.out_dim] + h if self.residual else h
        return out.transpose(0, 1)


class PreNorm(nn.Module):
    def __init__(self, dim: int, fn: nn.Module):
        super().__init__()
        self.norm = nn.LayerNorm(dim)
        self.fn = fn

    def forward(self, x, **kwargs):
        return self.fn(self.norm(x), **kwargs)


def _heads(x, heads):
    B, N, C = x.shape
    return x.reshape(B, N, heads, C // heads).transpose(1, 2)


def _merge(x):
    B, H, N, D = x.shape
    return x.transpose(1, 2).reshape(B, N, H * D)


class SelfAttention(nn.Module):
    def __init__(self, dim: int, heads: int, head_dim: int):
        super().__init__()
        self.heads = heads
        self.to_qkv = nn.Linear(dim, 3 * heads * head_dim, bias=False)
        self.to_out = nn.Sequential(nn.Linear(heads * head_dim, dim), nn.Dropout(0.0))

    def forward(self, x):
        q, k, v = (_heads(t, self.heads) for t in self.to_qkv(x).chunk(3, dim=-1))
        return self.to_out(_merge(nn.functional.scaled_dot_product_attention(q, k, v)))


class CrossAttention(nn.Module):
    def __init__(self, dim: int, context_dim: int, heads: int, head_dim: int):
        super().__init__()
        self.heads = heads
        self.to_q = nn.Linear(dim, heads * head_dim, bias=False)
        self.to_kv = nn.Linear(context_dim, 2 * heads * head_dim, bias=False)
        self.to_out = nn.Sequential(nn.Linear(heads * head_dim, dim), nn.Dropout(0.0))

    def forward(self, x, context):
        k, v = (_heads(t, self.heads) for t in self.to_kv(context).chunk(2, dim=-1))
        q = _heads(self.to_q(x), self.heads)
        return self.to_out(_merge(nn.functional.scaled_dot_product_attention(q, k, v)))


class FeedForward(nn.Module):
    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(dim, hidden), nn.GELU(), nn.Dropout(0.0), nn.Linear(hidden, dim),
                                 nn.Dropout(0.0))

    def forward(self, x):
        return self.net(x)


class DecoderLayers(nn.Module):
    def __init__(self, dim, depth, heads, head_dim, mlp_dim, context_dim):
        super().__init__()
        self.layers = nn.ModuleList(nn.ModuleList([
            PreNorm(dim, SelfAttention(dim, heads, head_dim)),
            PreNorm(dim, CrossAttention(dim, context_dim, heads, head_dim)),
            PreNorm(dim, FeedForward(dim, mlp_dim)),
        ]) for _ in range(depth))

    def forward(self, x, context):
        for self_attn, cross_attn, feedforward in self.layers:
            x = x + self_attn(x)
            x = x + cross_attn(x, context=context)
            x = x + feedforward(x)
        return x


class TokenDecoder(nn.Module):
    def __init__(self, dim, depth, heads, head_dim, mlp_dim, context_dim):
        super().__init__()
        self.to_token_embedding = nn.Linear(1, dim)
        self.pos_embedding = nn.Parameter(torch.randn(1, 1, dim))
        self.transformer = DecoderLayers(dim, depth, heads, head_dim, mlp_dim, context_dim)

    def forward(self, context):
        token = torch.zeros(context.shape[0], 1, 1, dtype=context.dtype, device=context.device)
        x = self.to_token_embedding(token) + self.pos_embedding
        return self.transformer(x, context)[:, 0]


class SmplHead(nn.Module):
    """Feature map (B,C,h,w) -> 6D pose (B,144), betas (B,10), weak-perspective camera (B,3)."""

    def __init__(self, context_dim=1280, dim=1024, depth=6, heads=8, head_dim=64, mlp_dim=1024, num_betas=10):
        super().__init__()
        self.transformer = TokenDecoder(dim, depth, heads, head_dim, mlp_dim, context_dim)
        self.decpose = nn.Linear(dim, 24 * 6)
        self.decshape = nn.Linear(dim, num_betas)
        self.deccam = nn.Linear(dim, 3)
        for layer in (self.decpose, self.decshape, self.deccam):
            nn.init.xavier_uniform_(layer.weight, gain=0.01)
        # Mean parameters; the checkpoint overwrites them. Identity rotations until then.
        self.register_buffer("init_body_pose", torch.tensor([[1.0, 0, 0, 0, 1, 0] * 24]))
        self.register_buffer("init_betas", torch.zeros(1, num_betas))
        self.register_buffer("init_cam", torch.tensor([[0.9, 0.0, 0.0]]))

    def forward(self, features):
        token = self.transformer(features.flatten(2).transpose(1, 2))
        return (self.decpose(token) + self.init_body_pose, self.decshape(token) + self.init_betas,
                self.deccam(token) + self.init_cam)
