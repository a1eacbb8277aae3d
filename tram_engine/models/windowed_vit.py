"""The plain ViT pieces that ViTDet's backbone and SAM's image encoder share: blocks on a token
grid (B, H, W, C), window attention with zero padding, and MViTv2's decomposed relative position
bias (one table per axis, resampled when the table was trained for another size).

Both official models build the same block; only the MLP's layer names differ (SAM `lin1`/`lin2`,
detectron2 through timm `fc1`/`fc2`), so the names are a constructor argument. Both use LayerNorm
eps 1e-6 and the exact (erf) GELU.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

SAM_MLP_NAMES = ("lin1", "lin2")
VITDET_MLP_NAMES = ("fc1", "fc2")


def window_partition(x: torch.Tensor, window: int) -> tuple[torch.Tensor, tuple[int, int]]:
    """(B, H, W, C) -> (B * windows, window, window, C), zero-padded at the bottom and right to a
    multiple of the window; also the padded (Hp, Wp)."""
    B, H, W, C = x.shape
    pad_h, pad_w = -H % window, -W % window
    if pad_h or pad_w:
        x = F.pad(x, (0, 0, 0, pad_w, 0, pad_h))
    Hp, Wp = H + pad_h, W + pad_w
    x = x.view(B, Hp // window, window, Wp // window, window, C)
    return x.permute(0, 1, 3, 2, 4, 5).reshape(-1, window, window, C), (Hp, Wp)


def window_unpartition(windows: torch.Tensor, window: int, padded_hw: tuple[int, int],
                       hw: tuple[int, int]) -> torch.Tensor:
    """The inverse of window_partition: (B * windows, window, window, C) -> (B, H, W, C), padding cut."""
    Hp, Wp = padded_hw
    H, W = hw
    B = windows.shape[0] // ((Hp // window) * (Wp // window))
    x = windows.view(B, Hp // window, Wp // window, window, window, -1)
    x = x.permute(0, 1, 3, 2, 4, 5).reshape(B, Hp, Wp, -1)
    return x[:, :H, :W].contiguous() if (Hp, Wp) != (H, W) else x


def get_rel_pos(q_size: int, k_size: int, rel_pos: torch.Tensor) -> torch.Tensor:
    """(q_size, k_size, C): the table row for each query/key offset along one axis.

    A table of another length is first resampled linearly (half-pixel centres) to 2 * max - 1
    rows; when the query and key axes differ in length, the shorter one's coordinates are
    stretched onto the longer one, as the official code does.
    """
    length = 2 * max(q_size, k_size) - 1
    if rel_pos.shape[0] != length:
        rel_pos = F.interpolate(rel_pos.T[None], size=length, mode="linear", align_corners=False)[0].T
    q_stretch = max(k_size / q_size, 1.0)
    k_stretch = max(q_size / k_size, 1.0)
    q_coords = torch.arange(q_size, device=rel_pos.device)[:, None] * q_stretch
    k_coords = torch.arange(k_size, device=rel_pos.device)[None, :] * k_stretch
    offsets = (q_coords - k_coords) + (k_size - 1) * k_stretch
    return rel_pos[offsets.long()]


def decomposed_rel_pos_bias(q: torch.Tensor, rel_pos_h: torch.Tensor, rel_pos_w: torch.Tensor,
                            q_size: tuple[int, int], k_size: tuple[int, int]) -> torch.Tensor:
    """The additive attention bias (..., q_h * q_w, k_h * k_w) from the unscaled queries
    q (..., q_h * q_w, C): bias[(y, x), (ky, kx)] = q(y, x) . Rh[y, ky] + q(y, x) . Rw[x, kx]."""
    q_h, q_w = q_size
    k_h, k_w = k_size
    Rh = get_rel_pos(q_h, k_h, rel_pos_h).to(q.dtype)
    Rw = get_rel_pos(q_w, k_w, rel_pos_w).to(q.dtype)
    grid_q = q.reshape(*q.shape[:-2], q_h, q_w, q.shape[-1])
    rel_h = torch.einsum("...yxc,ykc->...yxk", grid_q, Rh)
    rel_w = torch.einsum("...yxc,xkc->...yxk", grid_q, Rw)
    bias = rel_h[..., :, None] + rel_w[..., None, :]
    return bias.reshape(*q.shape[:-2], q_h * q_w, k_h * k_w)


def add_decomposed_rel_pos(attn: torch.Tensor, q: torch.Tensor, rel_pos_h: torch.Tensor, rel_pos_w: torch.Tensor,
                           q_size: tuple[int, int], k_size: tuple[int, int]) -> torch.Tensor:
    """attn (..., q_h * q_w, k_h * k_w) plus the decomposed relative position bias."""
    return attn + decomposed_rel_pos_bias(q, rel_pos_h, rel_pos_w, q_size, k_size)


class RelPosAttention(nn.Module):
    """Multi-head self-attention over a (B, H, W, C) grid with one fused qkv projection and, when
    `input_size` is given, the decomposed relative position bias sized for it."""

    def __init__(self, dim: int, heads: int, input_size: tuple[int, int] | None = None, qkv_bias: bool = True):
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim, bias=qkv_bias)
        self.proj = nn.Linear(dim, dim)
        self.use_rel_pos = input_size is not None
        if self.use_rel_pos:
            head_dim = dim // heads
            self.rel_pos_h = nn.Parameter(torch.zeros(2 * input_size[0] - 1, head_dim))
            self.rel_pos_w = nn.Parameter(torch.zeros(2 * input_size[1] - 1, head_dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        B, H, W, C = x.shape
        q, k, v = self.qkv(x).reshape(B, H * W, 3, self.heads, C // self.heads).permute(2, 0, 3, 1, 4)
        bias = None
        if self.use_rel_pos:
            bias = decomposed_rel_pos_bias(q, self.rel_pos_h, self.rel_pos_w, (H, W), (H, W))
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=bias)
        return self.proj(out.transpose(1, 2).reshape(B, H, W, C))


class TwoLayerMlp(nn.Module):
    """Linear, exact GELU, Linear; the two layers carry the names the checkpoint uses."""

    def __init__(self, dim: int, hidden: int, names: tuple[str, str] = SAM_MLP_NAMES):
        super().__init__()
        self.names = names
        setattr(self, names[0], nn.Linear(dim, hidden))
        setattr(self, names[1], nn.Linear(hidden, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        first, second = (getattr(self, name) for name in self.names)
        return second(F.gelu(first(x)))


class WindowedBlock(nn.Module):
    """Pre-norm transformer block on a (B, H, W, C) grid. window_size > 0 attends within
    non-overlapping windows (its relative position tables are window-sized); 0 attends globally
    over `input_size` (tables sized for it, resampled for other grids)."""

    def __init__(self, dim: int, heads: int, mlp_ratio: float = 4.0, window_size: int = 0,
                 input_size: tuple[int, int] = (64, 64), mlp_names: tuple[str, str] = SAM_MLP_NAMES,
                 norm_eps: float = 1e-6, use_rel_pos: bool = True, qkv_bias: bool = True):
        super().__init__()
        self.window_size = window_size
        table_size = (window_size, window_size) if window_size > 0 else tuple(input_size)
        self.norm1 = nn.LayerNorm(dim, eps=norm_eps)
        self.attn = RelPosAttention(dim, heads, table_size if use_rel_pos else None, qkv_bias)
        self.norm2 = nn.LayerNorm(dim, eps=norm_eps)
        self.mlp = TwoLayerMlp(dim, int(dim * mlp_ratio), mlp_names)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.norm1(x)
        if self.window_size > 0:
            hw = y.shape[1:3]
            windows, padded_hw = window_partition(y, self.window_size)
            y = window_unpartition(self.attn(windows), self.window_size, padded_hw, hw)
        else:
            y = self.attn(y)
        x = x + y
        return x + self.mlp(self.norm2(x))


class PatchEmbed(nn.Module):
    """Non-overlapping patches to a channels-last token grid: (B, 3, H, W) -> (B, H/p, W/p, dim)."""

    def __init__(self, dim: int, patch_size: int = 16, in_chans: int = 3):
        super().__init__()
        self.proj = nn.Conv2d(in_chans, dim, kernel_size=patch_size, stride=patch_size)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.proj(x).permute(0, 2, 3, 1)


def abs_pos_grid(pos_embed: torch.Tensor, has_cls_token: bool, hw: tuple[int, int]) -> torch.Tensor:
    """ViTDet's absolute position embedding (1, [1 +] S * S, C) as a (1, H, W, C) grid: the class
    token's entry dropped, the square grid resized bicubically (half-pixel centres) when S x S != hw."""
    if has_cls_token:
        pos_embed = pos_embed[:, 1:]
    side = math.isqrt(pos_embed.shape[1])
    if side * side != pos_embed.shape[1]:
        raise ValueError(f"position embedding of {pos_embed.shape[1]} entries is not a square grid")
    grid = pos_embed.reshape(1, side, side, -1)
    if (side, side) == tuple(hw):
        return grid
    resized = F.interpolate(grid.permute(0, 3, 1, 2), size=tuple(hw), mode="bicubic", align_corners=False)
    return resized.permute(0, 2, 3, 1)


class LayerNorm2d(nn.Module):
    """LayerNorm over the channels of a (B, C, H, W) map (eps 1e-6, as SAM and detectron2 use it)."""

    def __init__(self, channels: int, eps: float = 1e-6):
        super().__init__()
        self.weight = nn.Parameter(torch.ones(channels))
        self.bias = nn.Parameter(torch.zeros(channels))
        self.eps = eps

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        mean = x.mean(1, keepdim=True)
        var = (x - mean).pow(2).mean(1, keepdim=True)
        x = (x - mean) / torch.sqrt(var + self.eps)
        return self.weight[:, None, None] * x + self.bias[:, None, None]
