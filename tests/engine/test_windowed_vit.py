"""The shared windowed ViT block against plain loops: every window, head and query/key pair of the
attention with its relative position bias written out one by one."""

from __future__ import annotations

import math

import pytest
import torch

from tram_engine.models.windowed_vit import (
    VITDET_MLP_NAMES,
    PatchEmbed,
    WindowedBlock,
    abs_pos_grid,
    add_decomposed_rel_pos,
    get_rel_pos,
    window_partition,
    window_unpartition,
)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def randomise(module: torch.nn.Module, seed: int, std: float = 0.3) -> torch.nn.Module:
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(torch.randn(p.shape, generator=generator, dtype=torch.float64) * std)
    return module


def linear_resample_rows(table: torch.Tensor, length: int) -> torch.Tensor:
    """Rows resampled to `length` with half-pixel centres, one output row at a time."""
    n = table.shape[0]
    rows = []
    for i in range(length):
        src = max((i + 0.5) * n / length - 0.5, 0.0)
        lo = min(int(math.floor(src)), n - 1)
        hi = min(lo + 1, n - 1)
        w = src - lo
        rows.append((1 - w) * table[lo] + w * table[hi])
    return torch.stack(rows)


def naive_attention(tokens: torch.Tensor, attn, heads: int) -> torch.Tensor:
    """tokens (H, W, C) attending to each other, bias = q . Rh[dy] + q . Rw[dx], by loops."""
    H, W, C = tokens.shape
    d = C // heads
    rel_h = linear_resample_rows(attn.rel_pos_h.detach(), 2 * H - 1)
    rel_w = linear_resample_rows(attn.rel_pos_w.detach(), 2 * W - 1)
    flat = tokens.reshape(H * W, C)
    qkv = flat @ attn.qkv.weight.detach().T + attn.qkv.bias.detach()
    out = torch.zeros(H * W, C, dtype=tokens.dtype)
    for h in range(heads):
        q = qkv[:, h * d:(h + 1) * d]
        k = qkv[:, C + h * d:C + (h + 1) * d]
        v = qkv[:, 2 * C + h * d:2 * C + (h + 1) * d]
        logits = torch.zeros(H * W, H * W, dtype=tokens.dtype)
        for i in range(H * W):
            yi, xi = divmod(i, W)
            for j in range(H * W):
                yj, xj = divmod(j, W)
                bias = q[i] @ rel_h[yi - yj + H - 1] + q[i] @ rel_w[xi - xj + W - 1]
                logits[i, j] = (q[i] @ k[j]) / math.sqrt(d) + bias
        out[:, h * d:(h + 1) * d] = torch.softmax(logits, dim=1) @ v
    out = out @ attn.proj.weight.detach().T + attn.proj.bias.detach()
    return out.reshape(H, W, C)


def naive_block(x: torch.Tensor, block: WindowedBlock, heads: int, eps: float) -> torch.Tensor:
    """One sample (H, W, C): layer norm, windows over the zero-padded grid, residuals, erf GELU MLP."""
    H, W, C = x.shape

    def norm(t, layer):
        mean = t.mean(-1, keepdim=True)
        var = ((t - mean) ** 2).mean(-1, keepdim=True)
        return (t - mean) / torch.sqrt(var + eps) * layer.weight.detach() + layer.bias.detach()

    y = norm(x, block.norm1)
    s = block.window_size
    if s:
        Hp, Wp = -(-H // s) * s, -(-W // s) * s
        padded = torch.zeros(Hp, Wp, C, dtype=x.dtype)
        padded[:H, :W] = y   # padding is added after the norm: zero tokens that still act as keys
        attended = torch.zeros_like(padded)
        for wy in range(0, Hp, s):
            for wx in range(0, Wp, s):
                attended[wy:wy + s, wx:wx + s] = naive_attention(padded[wy:wy + s, wx:wx + s], block.attn, heads)
        y = attended[:H, :W]
    else:
        y = naive_attention(y, block.attn, heads)
    x = x + y
    fc1, fc2 = (getattr(block.mlp, name) for name in block.mlp.names)
    hidden = norm(x, block.norm2) @ fc1.weight.detach().T + fc1.bias.detach()
    hidden = 0.5 * hidden * (1 + torch.erf(hidden / math.sqrt(2)))
    return x + hidden @ fc2.weight.detach().T + fc2.bias.detach()


@pytest.mark.parametrize("window, grid", [(3, (6, 6)), (4, (5, 7)), (0, (3, 4))],
                         ids=["windows-exact", "windows-padded", "global"])
def test_block_matches_loops(window, grid):
    heads, dim = 2, 8
    block = randomise(WindowedBlock(dim, heads, 2.0, window, input_size=grid), seed=1).double()
    x = torch.randn(2, *grid, dim, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    out = block(x)
    for b in range(2):
        torch.testing.assert_close(out[b], naive_block(x[b], block, heads, 1e-6), rtol=1e-9, atol=1e-9)


def test_global_block_resamples_tables_for_another_grid():
    # tables trained for 4 x 4 (7 rows), used on a 3 x 5 grid: 5 and 9 rows by linear resampling
    block = randomise(WindowedBlock(8, 2, 2.0, 0, input_size=(4, 4)), seed=3).double()
    assert block.attn.rel_pos_h.shape == (7, 4)
    x = torch.randn(1, 3, 5, 8, generator=torch.Generator().manual_seed(4), dtype=torch.float64)
    torch.testing.assert_close(block(x)[0], naive_block(x[0], block, 2, 1e-6), rtol=1e-9, atol=1e-9)


def test_get_rel_pos_for_unequal_query_and_key_lengths():
    table = torch.arange(7.0)[:, None] * torch.tensor([[1.0, 10.0]])
    # 2 queries over 4 keys: query coordinates stretched by 2, offset 2*qi - kj + 3
    expected = torch.tensor([[3, 2, 1, 0], [5, 4, 3, 2]])
    torch.testing.assert_close(get_rel_pos(2, 4, table), table[expected])
    expected = torch.tensor([[2, 0], [3, 1], [4, 2], [5, 3]])   # 4 queries over 2 keys: qi - 2*kj + 2
    torch.testing.assert_close(get_rel_pos(4, 2, table), table[expected])


def test_add_decomposed_rel_pos_is_a_dense_bias():
    gen = torch.Generator().manual_seed(5)
    q = torch.randn(3, 2 * 3, 4, generator=gen, dtype=torch.float64)
    rel_h, rel_w = torch.randn(3, 4, generator=gen, dtype=torch.float64), torch.randn(5, 4, generator=gen,
                                                                                      dtype=torch.float64)
    attn = torch.randn(3, 6, 6, generator=gen, dtype=torch.float64)
    dense = attn.clone()
    for i in range(6):
        for j in range(6):
            (yi, xi), (yj, xj) = divmod(i, 3), divmod(j, 3)
            dense[:, i, j] += q[:, i] @ rel_h[yi - yj + 1] + q[:, i] @ rel_w[xi - xj + 2]
    torch.testing.assert_close(add_decomposed_rel_pos(attn, q, rel_h, rel_w, (2, 3), (2, 3)), dense)


def test_window_partition_round_trip_with_padding():
    x = torch.arange(2 * 5 * 7 * 3, dtype=torch.float32).reshape(2, 5, 7, 3)
    windows, padded = window_partition(x, 4)
    assert padded == (8, 8) and windows.shape == (2 * 4, 4, 4, 3)
    # window 1 of sample 0 is rows 0..3, columns 4..7, the last column padding
    torch.testing.assert_close(windows[1, :, :3], x[0, 0:4, 4:7])
    assert torch.all(windows[1, :, 3] == 0) and torch.all(windows[3, 1:] == 0)
    torch.testing.assert_close(window_unpartition(windows, 4, padded, (5, 7)), x)


def test_mlp_names_follow_the_layout():
    sam = WindowedBlock(8, 2, 4.0, 2, input_size=(4, 4))
    vitdet = WindowedBlock(8, 2, 4.0, 0, input_size=(4, 4), mlp_names=VITDET_MLP_NAMES)
    assert {k for k in sam.state_dict() if k.startswith("mlp.")} == {
        "mlp.lin1.weight", "mlp.lin1.bias", "mlp.lin2.weight", "mlp.lin2.bias"}
    assert {k for k in vitdet.state_dict() if k.startswith("mlp.")} == {
        "mlp.fc1.weight", "mlp.fc1.bias", "mlp.fc2.weight", "mlp.fc2.bias"}
    assert sam.attn.rel_pos_h.shape == (3, 4) and vitdet.attn.rel_pos_w.shape == (7, 4)
    assert sam.norm1.eps == 1e-6


def test_patch_embed_is_channels_last_patches():
    embed = randomise(PatchEmbed(5, patch_size=4), seed=6).double()
    x = torch.randn(1, 3, 8, 12, generator=torch.Generator().manual_seed(7), dtype=torch.float64)
    out = embed(x)
    assert out.shape == (1, 2, 3, 5)
    patch = x[0, :, 4:8, 8:12]
    expected = (embed.proj.weight.detach() * patch).sum(dim=(1, 2, 3)) + embed.proj.bias.detach()
    torch.testing.assert_close(out[0, 1, 2], expected)


def test_abs_pos_grid_drops_the_class_token_and_resizes():
    pos = torch.randn(1, 1 + 16, 3, generator=torch.Generator().manual_seed(8))
    torch.testing.assert_close(abs_pos_grid(pos, True, (4, 4)), pos[:, 1:].reshape(1, 4, 4, 3))
    resized = abs_pos_grid(pos, True, (6, 2))
    assert resized.shape == (1, 6, 2, 3)
    constant = torch.full((1, 17, 2), 0.7)
    torch.testing.assert_close(abs_pos_grid(constant, True, (5, 3)), torch.full((1, 5, 3, 2), 0.7))
