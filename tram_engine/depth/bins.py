"""ZoeDepth's metric head: seed bins, attractor refinement and the conditional log-binomial output.

ZoeD_N uses the unbounded ("softplus") bin centres and the inverse attractor, averaged over the
attractors of each level. The official layer calls the attractor function without passing its
configured alpha (1000), so the function defaults alpha = 300, gamma = 2 are what runs; we use
those.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

ATTRACTOR_ALPHA = 300.0
ATTRACTOR_GAMMA = 2


def _mlp(c_in: int, hidden: int, c_out: int, last: nn.Module | None) -> nn.Sequential:
    layers = [nn.Conv2d(c_in, hidden, 1), nn.ReLU(), nn.Conv2d(hidden, c_out, 1)]
    return nn.Sequential(*layers, *([last] if last is not None else []))


class SeedBinRegressor(nn.Module):
    """Initial bin centres (metres) per pixel of the bottleneck: 1x1 conv MLP, softplus."""

    def __init__(self, features: int, n_bins: int, hidden: int = 256):
        super().__init__()
        self._net = _mlp(features, hidden, n_bins, nn.Softplus())

    def forward(self, x):
        return self._net(x)


class Projector(nn.Module):
    """Bin embedding of a decoder feature map: 1x1 conv MLP."""

    def __init__(self, features: int, out: int, hidden: int = 128):
        super().__init__()
        self._net = _mlp(features, hidden, out, None)

    def forward(self, x):
        return self._net(x)


def inv_attractor(dx: torch.Tensor, alpha: float = ATTRACTOR_ALPHA, gamma: int = ATTRACTOR_GAMMA) -> torch.Tensor:
    """Shift of a bin centre towards an attractor at distance dx = a - c: dx / (1 + alpha dx^gamma)."""
    return dx / (1 + alpha * dx.pow(gamma))


class Attractor(nn.Module):
    """Attractor points from the bin embedding (plus the previous level's, resized); each bin
    centre moves by the mean inverse-attractor shift towards them."""

    def __init__(self, embedding: int, n_attractors: int, hidden: int = 128):
        super().__init__()
        self.n_attractors = n_attractors
        self._net = _mlp(embedding, hidden, n_attractors, nn.Softplus())

    def forward(self, x, centres, prev_embedding):
        prev = F.interpolate(prev_embedding, x.shape[-2:], mode="bilinear", align_corners=True)
        points = self._net(x + prev)                                    # (B, A, h, w)
        centres = F.interpolate(centres, points.shape[-2:], mode="bilinear", align_corners=True)
        shift = torch.zeros_like(centres)
        for i in range(self.n_attractors):       # one attractor at a time: no (B, A, bins, h, w) tensor
            shift = shift + inv_attractor(points[:, i:i + 1] - centres)
        return centres + shift / self.n_attractors


def log_binom(n: torch.Tensor, k: torch.Tensor, eps: float = 1e-7) -> torch.Tensor:
    """Stirling's log C(n, k) without the half-log terms, as ZoeDepth computes it."""
    n, k = n + eps, k + eps
    return n * torch.log(n) - k * torch.log(k) - (n - k) * torch.log(n - k + eps)


class LogBinomial(nn.Module):
    def __init__(self, n_classes: int):
        super().__init__()
        self.K = n_classes
        self.register_buffer("k_idx", torch.arange(n_classes).view(1, -1, 1, 1))
        self.register_buffer("K_minus_1", torch.tensor([n_classes - 1.0]).view(1, 1, 1, 1))

    def forward(self, p: torch.Tensor, t: torch.Tensor, eps: float = 1e-4) -> torch.Tensor:
        """p: (B,H,W) success probability, t: (B,1,H,W) temperature -> (B,K,H,W) probabilities."""
        p = p.unsqueeze(1)
        k = self.k_idx.to(p.dtype)
        logits = (log_binom(self.K_minus_1.to(p.dtype), k) + k * torch.log(p.clamp(eps, 1))
                  + (self.K - 1 - k) * torch.log((1 - p).clamp(eps, 1)))
        return torch.softmax(logits / t, dim=1)


class ConditionalLogBinomial(nn.Module):
    """Per pixel, (p, t) from the head features and the bin embedding, each as a ratio of two
    softplus outputs; t is mapped to [min_temp, max_temp]."""

    def __init__(self, features: int, condition: int, n_classes: int, min_temp: float, max_temp: float,
                 p_eps: float = 1e-4):
        super().__init__()
        self.min_temp, self.max_temp, self.p_eps = min_temp, max_temp, p_eps
        self.log_binomial_transform = LogBinomial(n_classes)
        hidden = (features + condition) // 2
        self.mlp = nn.Sequential(nn.Conv2d(features + condition, hidden, 1), nn.GELU(),
                                 nn.Conv2d(hidden, 4, 1), nn.Softplus())

    def forward(self, x, cond):
        pt = self.mlp(torch.cat([x, cond], dim=1)) + self.p_eps
        p = pt[:, 0] / (pt[:, 0] + pt[:, 1])
        t = (pt[:, 2] / (pt[:, 2] + pt[:, 3])).unsqueeze(1)
        t = (self.max_temp - self.min_temp) * t + self.min_temp
        return self.log_binomial_transform(p, t)
