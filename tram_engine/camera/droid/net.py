"""DroidNet: feature/context encoders and the update operator, named as in the released droid.pth.

Everything works on flat batches: images (N, 3, H, W), per-edge maps (E, C, h, w) at 1/8 of the
image size. Training-only pieces of the original (gradient clipping layers) are left out; they
hold no parameters, so the state_dict names and positions are unchanged.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .corr import LEVELS, RADIUS

MEAN = (0.485, 0.456, 0.406)
STD = (0.229, 0.224, 0.225)
CORR_CHANNELS = LEVELS * (2 * RADIUS + 1) ** 2      # 196
UPMASK_CHANNELS = 8 * 8 * 9


def _norm(kind: str, planes: int) -> nn.Module:
    return nn.InstanceNorm2d(planes) if kind == "instance" else nn.Sequential()


class ResidualBlock(nn.Module):
    def __init__(self, in_planes: int, planes: int, norm: str, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(in_planes, planes, 3, padding=1, stride=stride)
        self.conv2 = nn.Conv2d(planes, planes, 3, padding=1)
        self.norm1, self.norm2 = _norm(norm, planes), _norm(norm, planes)
        self.downsample = None if stride == 1 else nn.Sequential(nn.Conv2d(in_planes, planes, 1, stride=stride),
                                                                 _norm(norm, planes))

    def forward(self, x):
        y = F.relu(self.norm1(self.conv1(x)))
        y = F.relu(self.norm2(self.conv2(y)))
        if self.downsample is not None:
            x = self.downsample(x)
        return F.relu(x + y)


class BasicEncoder(nn.Module):
    """7x7 stride-2 stem, residual stages at 32, 64 (/2), 128 (/2), 1x1 to `out_dim`: 1/8 resolution."""

    def __init__(self, out_dim: int, norm: str):
        super().__init__()
        self.conv1 = nn.Conv2d(3, 32, 7, stride=2, padding=3)
        self.norm1 = _norm(norm, 32)
        self.layer1 = nn.Sequential(ResidualBlock(32, 32, norm), ResidualBlock(32, 32, norm))
        self.layer2 = nn.Sequential(ResidualBlock(32, 64, norm, 2), ResidualBlock(64, 64, norm))
        self.layer3 = nn.Sequential(ResidualBlock(64, 128, norm, 2), ResidualBlock(128, 128, norm))
        self.conv2 = nn.Conv2d(128, out_dim, 1)

    def forward(self, x):
        x = F.relu(self.norm1(self.conv1(x)))
        return self.conv2(self.layer3(self.layer2(self.layer1(x))))


class ConvGRU(nn.Module):
    """3x3 ConvGRU whose gates also see a global context vector (mean of sigmoid(w h) * h)."""

    def __init__(self, hidden: int = 128, inputs: int = 320):
        super().__init__()
        self.convz = nn.Conv2d(hidden + inputs, hidden, 3, padding=1)
        self.convr = nn.Conv2d(hidden + inputs, hidden, 3, padding=1)
        self.convq = nn.Conv2d(hidden + inputs, hidden, 3, padding=1)
        self.w = nn.Conv2d(hidden, hidden, 1)
        self.convz_glo = nn.Conv2d(hidden, hidden, 1)
        self.convr_glo = nn.Conv2d(hidden, hidden, 1)
        self.convq_glo = nn.Conv2d(hidden, hidden, 1)

    def forward(self, h, *inputs):
        x = torch.cat(inputs, dim=1)
        hx = torch.cat([h, x], dim=1)
        glo = (torch.sigmoid(self.w(h)) * h).mean(dim=(2, 3), keepdim=True)
        z = torch.sigmoid(self.convz(hx) + self.convz_glo(glo))
        r = torch.sigmoid(self.convr(hx) + self.convr_glo(glo))
        q = torch.tanh(self.convq(torch.cat([r * h, x], dim=1)) + self.convq_glo(glo))
        return (1 - z) * h + z * q


class GraphAgg(nn.Module):
    """Averages the hidden state over the edges that share a source frame, then predicts that
    frame's depth damping eta (softplus x 0.01) and its convex-upsampling mask."""

    def __init__(self):
        super().__init__()
        self.conv1 = nn.Conv2d(128, 128, 3, padding=1)
        self.conv2 = nn.Conv2d(128, 128, 3, padding=1)
        self.eta = nn.Sequential(nn.Conv2d(128, 1, 3, padding=1), nn.Softplus())
        self.upmask = nn.Sequential(nn.Conv2d(128, UPMASK_CHANNELS, 1))

    def forward(self, net, ii):
        sources, inv = torch.unique(ii, return_inverse=True)
        x = F.relu(self.conv1(net))
        summed = torch.zeros((len(sources),) + x.shape[1:], dtype=x.dtype, device=x.device).index_add_(0, inv, x)
        counts = torch.bincount(inv, minlength=len(sources)).to(x.dtype)
        x = F.relu(self.conv2(summed / counts[:, None, None, None]))
        return sources, 0.01 * self.eta(x)[:, 0], self.upmask(x)


class UpdateModule(nn.Module):
    def __init__(self):
        super().__init__()
        self.corr_encoder = nn.Sequential(nn.Conv2d(CORR_CHANNELS, 128, 1), nn.ReLU(inplace=True),
                                          nn.Conv2d(128, 128, 3, padding=1), nn.ReLU(inplace=True))
        self.flow_encoder = nn.Sequential(nn.Conv2d(4, 128, 7, padding=3), nn.ReLU(inplace=True),
                                          nn.Conv2d(128, 64, 3, padding=1), nn.ReLU(inplace=True))
        self.weight = nn.Sequential(nn.Conv2d(128, 128, 3, padding=1), nn.ReLU(inplace=True),
                                    nn.Conv2d(128, 2, 3, padding=1), nn.Sigmoid())
        self.delta = nn.Sequential(nn.Conv2d(128, 128, 3, padding=1), nn.ReLU(inplace=True),
                                   nn.Conv2d(128, 2, 3, padding=1))
        self.gru = ConvGRU(128, 128 + 128 + 64)
        self.agg = GraphAgg()

    def forward(self, net, inp, corr, motion, ii):
        """net, inp (E,128,h,w); corr (E,196,h,w); motion (E,4,h,w) = [flow so far, target - current].

        Returns the new hidden state, the flow revision and confidence (E,h,w,2), and per unique
        source frame (sorted): the frame ids, eta (U,h,w) and the upsampling mask (U,576,h,w)."""
        c = self.corr_encoder(corr)
        m = self.flow_encoder(motion.clamp(-64.0, 64.0))
        net = self.gru(net, inp, c, m)
        delta = self.delta(net).permute(0, 2, 3, 1)
        weight = self.weight(net).permute(0, 2, 3, 1)
        sources, eta, upmask = self.agg(net, ii)
        return net, delta, weight, sources, eta, upmask


class DroidNet(nn.Module):
    def __init__(self):
        super().__init__()
        self.fnet = BasicEncoder(128, "instance")
        self.cnet = BasicEncoder(256, "none")
        self.update = UpdateModule()

    @staticmethod
    def normalise(images_bgr: torch.Tensor) -> torch.Tensor:
        """uint8-range BGR (N,3,H,W) -> ImageNet-normalised RGB, the encoders' input."""
        x = images_bgr[:, [2, 1, 0]].float() / 255.0
        mean = torch.tensor(MEAN, dtype=x.dtype, device=x.device)[:, None, None]
        std = torch.tensor(STD, dtype=x.dtype, device=x.device)[:, None, None]
        return (x - mean) / std

    def features(self, images: torch.Tensor) -> torch.Tensor:
        return self.fnet(images)

    def context(self, images: torch.Tensor):
        """(hidden state tanh, input features relu), 128 channels each."""
        net, inp = self.cnet(images).split([128, 128], dim=1)
        return torch.tanh(net), F.relu(inp)


def convex_upsample(data: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """data (U, h, w) at 1/8, mask (U, 576, h, w) -> (U, 8h, 8w): each fine pixel is a softmax
    weighted mix of the 3x3 coarse neighbours (zeros beyond the border, as DROID pads)."""
    U, h, w = data.shape
    weights = torch.softmax(mask.reshape(U, 9, 8, 8, h, w), dim=1)
    patches = F.unfold(data[:, None], [3, 3], padding=1).reshape(U, 9, 1, 1, h, w)
    up = (weights * patches).sum(1)                       # (U, 8, 8, h, w): sub-row, sub-column
    return up.permute(0, 3, 1, 4, 2).reshape(U, 8 * h, 8 * w)
