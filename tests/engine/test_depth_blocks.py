"""Each ZoeD_N block at toy widths against reference maths written out independently here
(explicit loops, numpy, OpenCV), so a wrong index convention, formula or constant shows."""

import math

import cv2
import numpy as np
import pytest
import torch
import torch.nn.functional as F

from tram_engine.depth.beit import Attention, BeitBackbone, BeitConfig, Block, ProjectReadout, relative_position_index
from tram_engine.depth.bins import Attractor, ConditionalLogBinomial, LogBinomial, SeedBinRegressor
from tram_engine.depth.dpt import DPTConfig, FusionBlock, MidasDPT
from tram_engine.depth.zoedepth import ZoeConfig

GEN = torch.Generator().manual_seed(7)


def randomise(module, std=0.3):
    for p in module.parameters():
        p.data = torch.randn(p.shape, generator=GEN) * std
    return module


def bilinear_align_corners(img: np.ndarray, out_h: int, out_w: int) -> np.ndarray:
    """(C,H,W) resize with corner pixels aligned, written from the definition."""
    C, H, W = img.shape
    out = np.zeros((C, out_h, out_w))
    for i in range(out_h):
        y = i * (H - 1) / (out_h - 1) if out_h > 1 else 0.0
        y0 = min(int(math.floor(y)), H - 1)
        y1, fy = min(y0 + 1, H - 1), y - y0
        for j in range(out_w):
            x = j * (W - 1) / (out_w - 1) if out_w > 1 else 0.0
            x0 = min(int(math.floor(x)), W - 1)
            x1, fx = min(x0 + 1, W - 1), x - x0
            out[:, i, j] = ((1 - fy) * ((1 - fx) * img[:, y0, x0] + fx * img[:, y0, x1])
                            + fy * ((1 - fx) * img[:, y1, x0] + fx * img[:, y1, x1]))
    return out


# --- BEiT -------------------------------------------------------------------------------------

@pytest.mark.parametrize("gh,gw", [(4, 4), (3, 5)])
def test_relative_position_index_by_pairs(gh, gw):
    index = relative_position_index(gh, gw).numpy()
    rows = (2 * gh - 1) * (2 * gw - 1)
    cells = [(y, x) for y in range(gh) for x in range(gw)]
    for a, (ya, xa) in enumerate(cells):
        for b, (yb, xb) in enumerate(cells):
            assert index[1 + a, 1 + b] == (ya - yb + gh - 1) * (2 * gw - 1) + (xa - xb + gw - 1)
    assert (index[0, 1:] == rows).all() and (index[1:, 0] == rows + 1).all() and index[0, 0] == rows + 2
    full = relative_position_index(24, 24)
    assert full.shape == (577, 577) and int(full.max()) == 2211     # the 2212-row table of BEiT-L/16-384


def reference_attention(attn: Attention, x: torch.Tensor, gh: int, gw: int) -> torch.Tensor:
    """Per batch item and head: softmax(q k^T / sqrt(d) + bias) v with an explicit loop; the bias
    table resized with OpenCV's bilinear (half-pixel centres, as align_corners=False)."""
    B, N, C = x.shape
    H = attn.heads
    d = C // H
    W = attn.qkv.weight.detach().numpy()
    Wq, Wk, Wv = W[:C], W[C:2 * C], W[2 * C:]
    table = attn.relative_position_bias_table.detach().numpy()
    side = 2 * attn.grid - 1
    pairs = table[:side * side].reshape(side, side, H)
    pairs = cv2.resize(pairs, (2 * gw - 1, 2 * gh - 1), interpolation=cv2.INTER_LINEAR).reshape(-1, H)
    full = np.concatenate([pairs, table[side * side:]])
    cells = [(y, xx) for y in range(gh) for xx in range(gw)]
    bias = np.zeros((H, N, N))
    for a in range(N):
        for b in range(N):
            if a == 0 and b == 0:
                row = len(full) - 1
            elif a == 0:
                row = len(full) - 3
            elif b == 0:
                row = len(full) - 2
            else:
                (ya, xa), (yb, xb) = cells[a - 1], cells[b - 1]
                row = (ya - yb + gh - 1) * (2 * gw - 1) + (xa - xb + gw - 1)
            bias[:, a, b] = full[row]
    xs = x.detach().numpy()
    out = np.zeros((B, N, C))
    for n in range(B):
        q = xs[n] @ Wq.T + attn.q_bias.detach().numpy()
        k = xs[n] @ Wk.T
        v = xs[n] @ Wv.T + attn.v_bias.detach().numpy()
        for h in range(H):
            sl = slice(h * d, (h + 1) * d)
            logits = np.einsum("id,jd->ij", q[:, sl], k[:, sl]) / math.sqrt(d) + bias[h]
            w = np.exp(logits - logits.max(1, keepdims=True))
            out[n, :, sl] = (w / w.sum(1, keepdims=True)) @ v[:, sl]
    return torch.from_numpy(out @ attn.proj.weight.detach().numpy().T + attn.proj.bias.detach().numpy()).float()


@pytest.mark.parametrize("gh,gw", [(4, 4), (3, 5), (5, 6)])
def test_attention_with_relative_position_bias(gh, gw):
    attn = randomise(Attention(16, 2, grid=4))
    x = torch.randn(2, 1 + gh * gw, 16, generator=GEN)
    with torch.no_grad():
        ours = attn(x, (gh, gw))
    torch.testing.assert_close(ours, reference_attention(attn, x, gh, gw), atol=1e-5, rtol=1e-4)


def test_block_layer_scale_and_mlp():
    cfg = BeitConfig(embed_dim=16, depth=1, heads=2, grid=4, hooks=(0,), features=(4, 4, 4, 4))
    block = randomise(Block(cfg))
    x = torch.randn(1, 1 + 12, 16, generator=GEN)

    def ln(t, m):
        mu, var = t.mean(-1, keepdim=True), t.var(-1, unbiased=False, keepdim=True)
        return (t - mu) / torch.sqrt(var + 1e-6) * m.weight + m.bias

    with torch.no_grad():
        y = x + block.gamma_1 * reference_attention(block.attn, ln(x, block.norm1), 3, 4)
        h = ln(y, block.norm2) @ block.mlp.fc1.weight.T + block.mlp.fc1.bias
        h = 0.5 * h * (1 + torch.erf(h / math.sqrt(2)))              # exact GELU
        y = y + block.gamma_2 * (h @ block.mlp.fc2.weight.T + block.mlp.fc2.bias)
        torch.testing.assert_close(block(x, (3, 4)), y, atol=1e-5, rtol=1e-4)


def test_project_readout_pairs_each_patch_with_cls():
    ro = randomise(ProjectReadout(6))
    x = torch.randn(2, 5, 6, generator=GEN)
    lin = ro.project[0]
    with torch.no_grad():
        for n in range(2):
            for i in range(1, 5):
                feat = torch.cat([x[n, i], x[n, 0]])
                expect = F.gelu(lin.weight @ feat + lin.bias)
                torch.testing.assert_close(ro(x)[n, i - 1], expect)


@pytest.mark.parametrize("h,w", [(64, 96), (80, 112)])
def test_reassemble_levels_are_4_8_16_32_strides(h, w):
    cfg = ZoeConfig.tiny().beit
    backbone = randomise(BeitBackbone(cfg), 0.05)
    with torch.no_grad():
        levels = backbone(torch.randn(1, 3, h, w, generator=GEN))
    gh, gw = h // 16, w // 16
    assert [tuple(t.shape[1:]) for t in levels] == [
        (8, gh * 4, gw * 4), (16, gh * 2, gw * 2), (32, gh, gw), (32, (gh + 1) // 2, (gw + 1) // 2)]


# --- DPT ----------------------------------------------------------------------------------------

def test_fusion_block_against_explicit_ops():
    block = randomise(FusionBlock(4), 0.2)
    x, skip = torch.randn(1, 4, 3, 5, generator=GEN), torch.randn(1, 4, 3, 5, generator=GEN)

    def rcu(unit, t):
        a = F.conv2d(torch.clamp(t, min=0), unit.conv1.weight, unit.conv1.bias, padding=1)
        return t + F.conv2d(torch.clamp(a, min=0), unit.conv2.weight, unit.conv2.bias, padding=1)

    with torch.no_grad():
        merged = rcu(block.resConfUnit2, x + rcu(block.resConfUnit1, skip))
        for size, out_hw in ((None, (6, 10)), ((7, 4), (7, 4))):
            up = torch.from_numpy(bilinear_align_corners(merged[0].numpy(), *out_hw)).float()[None]
            expect = torch.einsum("oc,bchw->bohw", block.out_conv.weight[:, :, 0, 0], up) \
                + block.out_conv.bias[:, None, None]
            torch.testing.assert_close(block(x, skip, size=size), expect, atol=1e-5, rtol=1e-4)


def test_decoder_shapes_on_odd_grid():
    cfg = ZoeConfig.tiny()
    net = randomise(MidasDPT(cfg.beit, DPTConfig(features=16, head_features=8)), 0.05)
    with torch.no_grad():
        out = net(torch.randn(2, 3, 80, 112, generator=GEN))      # 5 x 7 patches
    assert tuple(out["l4_rn"].shape) == (2, 16, 3, 4)
    assert [tuple(p.shape[2:]) for p in out["fusion"]] == [(5, 7), (10, 14), (20, 28), (40, 56)]
    assert tuple(out["out_conv"].shape) == (2, 8, 80, 112) and tuple(out["rel_depth"].shape) == (2, 80, 112)
    assert (out["out_conv"] >= 0).all() and (out["rel_depth"] >= 0).all()     # relu, non_negative head


# --- metric bins head ---------------------------------------------------------------------------

def conv1x1(seq_conv, x):
    return np.einsum("oc,bchw->bohw", seq_conv.weight.detach().numpy()[:, :, 0, 0], x) \
        + seq_conv.bias.detach().numpy()[None, :, None, None]


def test_seed_bin_centres_are_softplus_of_mlp():
    reg = randomise(SeedBinRegressor(6, n_bins=5, hidden=7))
    x = np.random.default_rng(0).normal(size=(1, 6, 2, 3)).astype(np.float32)
    h = np.maximum(conv1x1(reg._net[0], x), 0)
    expect = np.log1p(np.exp(conv1x1(reg._net[2], h)))
    with torch.no_grad():
        got = reg(torch.from_numpy(x)).numpy()
    np.testing.assert_allclose(got, expect, rtol=1e-5, atol=1e-6)
    assert (got > 0).all()


def test_attractor_update_formula():
    att = randomise(Attractor(embedding=4, n_attractors=3, hidden=5), 0.5)
    rng = np.random.default_rng(1)
    emb = rng.normal(size=(1, 4, 2, 3)).astype(np.float32)
    prev = rng.normal(size=(1, 4, 2, 3)).astype(np.float32)
    centres = rng.uniform(0.1, 0.4, size=(1, 6, 2, 3)).astype(np.float32)
    h = np.maximum(conv1x1(att._net[0], emb + prev), 0)
    points = np.log1p(np.exp(conv1x1(att._net[2], h)))           # (1, 3, 2, 3) attractor positions
    expect = centres.copy()
    for b in range(6):
        shift = 0.0
        for a in range(3):
            dx = points[:, a] - centres[:, b]
            shift = shift + dx / (1 + 300.0 * dx ** 2)             # alpha 300, gamma 2, as run officially
        expect[:, b] += shift / 3
    with torch.no_grad():
        got = att(torch.from_numpy(emb), torch.from_numpy(centres), torch.from_numpy(prev)).numpy()
    np.testing.assert_allclose(got, expect, rtol=1e-5, atol=1e-6)


def test_one_attractor_pulls_without_overshoot():
    att = Attractor(embedding=1, n_attractors=1, hidden=1)
    with torch.no_grad():
        att._net[0].weight.fill_(0)
        att._net[0].bias.fill_(0)
        att._net[2].weight.fill_(0)
        att._net[2].bias.fill_(math.log(math.expm1(2.0)))          # softplus -> attractor at 2.0 m
        centres = torch.linspace(1.9, 2.1, 9).view(1, 9, 1, 1)
        moved = att(torch.zeros(1, 1, 1, 1), centres, torch.zeros(1, 1, 1, 1))
    before, after = (centres - 2.0).abs(), (moved - 2.0).abs()
    assert (after <= before + 1e-7).all() and (after[before > 1e-3] < before[before > 1e-3]).all()
    assert torch.all(torch.sign(moved - 2.0) * torch.sign(centres - 2.0) >= 0)


def stirling_distribution(p: float, t: float, K: int) -> np.ndarray:
    n = K - 1 + 1e-7
    logits = []
    for k in range(K):
        kk = k + 1e-7
        lb = n * math.log(n) - kk * math.log(kk) - (n - kk) * math.log(n - kk + 1e-7)
        pc, qc = min(max(p, 1e-4), 1), min(max(1 - p, 1e-4), 1)
        logits.append((lb + k * math.log(pc) + (K - 1 - k) * math.log(qc)) / t)
    w = np.exp(np.array(logits) - max(logits))
    return w / w.sum()


@pytest.mark.parametrize("p,t", [(0.3, 1.0), (0.8, 0.05), (0.02, 5.0)])
def test_log_binomial_distribution(p, t):
    K = 64
    dist = LogBinomial(K)(torch.full((1, 1, 1), p), torch.full((1, 1, 1, 1), t))[0, :, 0, 0].double().numpy()
    # float32 logits of a few hundred, divided by t: about 1e-3 relative error at t = 0.05
    np.testing.assert_allclose(dist, stirling_distribution(p, t, K), rtol=2e-3, atol=1e-6)
    assert dist.sum() == pytest.approx(1.0, abs=1e-6)
    if t == 1.0:
        mean = float((np.arange(K) * dist).sum())
        assert mean == pytest.approx((K - 1) * p, abs=0.6)         # a binomial's mean, up to Stirling
    # a sharper distribution (lower t) peaks at the binomial mode
    assert abs(int(dist.argmax()) - round((K - 1) * p)) <= 1


def test_conditional_log_binomial_and_expected_depth():
    head = randomise(ConditionalLogBinomial(features=3, condition=2, n_classes=8, min_temp=0.0212, max_temp=50.0))
    rng = np.random.default_rng(2)
    x = rng.normal(size=(1, 3, 2, 2)).astype(np.float32)
    cond = rng.normal(size=(1, 2, 2, 2)).astype(np.float32)
    h = conv1x1(head.mlp[0], np.concatenate([x, cond], 1))
    h = 0.5 * h * (1 + np.vectorize(math.erf)(h / math.sqrt(2)))
    pt = np.log1p(np.exp(conv1x1(head.mlp[2], h))) + 1e-4
    with torch.no_grad():
        probs = head(torch.from_numpy(x), torch.from_numpy(cond)).double().numpy()
    centres = rng.uniform(0.5, 9.0, size=(1, 8, 2, 2))
    for i in range(2):
        for j in range(2):
            p = pt[0, 0, i, j] / (pt[0, 0, i, j] + pt[0, 1, i, j])
            t = 0.0212 + (50.0 - 0.0212) * pt[0, 2, i, j] / (pt[0, 2, i, j] + pt[0, 3, i, j])
            ref = stirling_distribution(p, t, 8)
            np.testing.assert_allclose(probs[0, :, i, j], ref, atol=2e-6)
            depth = float((probs[0, :, i, j] * centres[0, :, i, j]).sum())
            assert centres[0, :, i, j].min() <= depth <= centres[0, :, i, j].max()


def test_index_cache_from_inference_mode_allows_gradients_later():
    attn = Attention(8, 2, grid=4)
    with torch.inference_mode():
        attn(torch.randn(1, 7, 8), (2, 3))          # fills the per-grid index cache
    x = torch.randn(1, 7, 8, requires_grad=True)
    attn(x, (2, 3)).sum().backward()                 # an inference tensor here would raise
    assert x.grad is not None and torch.isfinite(x.grad).all()
