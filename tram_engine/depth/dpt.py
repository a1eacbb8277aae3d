"""MiDaS DPT decoder ("scratch") on the BEiT backbone: the relative-depth network inside ZoeDepth.

Returns, besides the relative depth, the features ZoeDepth reads through forward hooks in the
official code: the 32-channel head activation, layer4_rn and the four fusion outputs.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from .beit import BeitBackbone, BeitConfig


class ResidualConvUnit(nn.Module):
    """relu -> conv3x3 -> relu -> conv3x3, plus the input (MiDaS, no batch norm)."""

    def __init__(self, features: int):
        super().__init__()
        self.conv1 = nn.Conv2d(features, features, 3, padding=1)
        self.conv2 = nn.Conv2d(features, features, 3, padding=1)

    def forward(self, x):
        return x + self.conv2(F.relu(self.conv1(F.relu(x))))


class FusionBlock(nn.Module):
    """DPT fusion: add the refined skip feature, refine, upsample (bilinear, align_corners=True) to
    `size` or by 2, then a 1x1 conv."""

    def __init__(self, features: int):
        super().__init__()
        self.resConfUnit1 = ResidualConvUnit(features)
        self.resConfUnit2 = ResidualConvUnit(features)
        self.out_conv = nn.Conv2d(features, features, 1)

    def forward(self, x, skip=None, size=None):
        if skip is not None:
            x = x + self.resConfUnit1(skip)
        x = self.resConfUnit2(x)
        if size is None:
            x = F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=True)
        else:
            x = F.interpolate(x, size=tuple(size), mode="bilinear", align_corners=True)
        return self.out_conv(x)


class Upsample2(nn.Module):
    def forward(self, x):
        return F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=True)


@dataclass(frozen=True)
class DPTConfig:
    features: int = 256
    head_features: int = 32


class Scratch(nn.Module):
    def __init__(self, in_features: tuple, cfg: DPTConfig):
        super().__init__()
        f = cfg.features
        for i, c in enumerate(in_features, start=1):
            self.add_module(f"layer{i}_rn", nn.Conv2d(c, f, 3, padding=1, bias=False))
        for i in range(1, 5):
            self.add_module(f"refinenet{i}", FusionBlock(f))
        # Official head: conv, upsample x2, conv, relu, conv1x1, relu (non_negative); names .0/.2/.4
        self.output_conv = nn.Sequential(
            nn.Conv2d(f, f // 2, 3, padding=1), Upsample2(), nn.Conv2d(f // 2, cfg.head_features, 3, padding=1),
            nn.ReLU(), nn.Conv2d(cfg.head_features, 1, 1), nn.ReLU())


class MidasDPT(nn.Module):
    """MiDaS DPT_BEiT_L_384 (DPTDepthModel, readout 'project', non_negative)."""

    def __init__(self, beit: BeitConfig, dpt: DPTConfig):
        super().__init__()
        self.pretrained = BeitBackbone(beit)
        self.scratch = Scratch(beit.features, dpt)

    def forward(self, x: torch.Tensor) -> dict:
        s = self.scratch
        l1, l2, l3, l4 = self.pretrained(x)
        r1, r2, r3, r4 = s.layer1_rn(l1), s.layer2_rn(l2), s.layer3_rn(l3), s.layer4_rn(l4)
        p4 = s.refinenet4(r4, size=r3.shape[2:])
        p3 = s.refinenet3(p4, r3, size=r2.shape[2:])
        p2 = s.refinenet2(p3, r2, size=r1.shape[2:])
        p1 = s.refinenet1(p2, r1)
        head = s.output_conv
        out_conv = head[3](head[2](head[1](head[0](p1))))      # the activation ZoeDepth hooks (32 ch)
        rel = head[5](head[4](out_conv))[:, 0]
        return {"rel_depth": rel, "out_conv": out_conv, "l4_rn": r4, "fusion": [p4, p3, p2, p1]}
