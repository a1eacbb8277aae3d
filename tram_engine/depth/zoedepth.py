"""ZoeDepth ZoeD_N (checkpoint ZoeD_M12_N.pt), the metric depth network TRAM uses for the scale.

Module names and shapes follow the released file (535 keys; see
../shared/docs/checkpoints/zoedepth_n_state_dict.json): `core.core` is MiDaS DPT_BEiT_L_384, the
rest is ZoeDepth's single metric head. Inference follows ZoeDepth's `infer_pil` defaults, which TRAM
uses: reflect padding of int(sqrt(h/2)*3) / int(sqrt(w/2)*3) pixels, a resize keeping the aspect
ratio to about 384x512 in multiples of 32 (bilinear, align_corners=True), normalisation to [-1, 1],
bicubic resize of the output back, crop, and the mean with the horizontally flipped prediction.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..models.checkpoint import CheckpointSpec, load_module, read_checkpoint, register_checkpoint, state_dict_entry
from .base import DepthBackend, check_images, float32_region
from .beit import BeitConfig, relative_position_index
from .bins import Attractor, ConditionalLogBinomial, Projector, SeedBinRegressor
from .dpt import DPTConfig, MidasDPT


@dataclass(frozen=True)
class ZoeConfig:
    beit: BeitConfig = field(default_factory=BeitConfig)
    dpt: DPTConfig = field(default_factory=DPTConfig)
    n_bins: int = 64
    bin_embedding_dim: int = 128
    n_attractors: tuple = (16, 8, 4, 1)
    seed_hidden: int = 256
    projector_hidden: int = 128
    attractor_hidden: int = 128
    min_temp: float = 0.0212
    max_temp: float = 50.0
    min_depth: float = 1e-3
    max_depth: float = 10.0
    net_size: tuple = (384, 512)         # (h, w) the resize aims at, aspect ratio kept
    multiple_of: int = 32

    @classmethod
    def tiny(cls) -> ZoeConfig:
        """The same architecture at toy widths (a few thousand parameters), for tests."""
        return cls(beit=BeitConfig(embed_dim=32, depth=4, heads=2, grid=4, num_classes=5, hooks=(0, 1, 2, 3),
                                   features=(8, 16, 32, 32)),
                   dpt=DPTConfig(features=16, head_features=8), n_bins=8, bin_embedding_dim=8,
                   n_attractors=(4, 2, 2, 1), seed_hidden=16, projector_hidden=8, attractor_hidden=8,
                   net_size=(64, 96))


def net_input_size(h: int, w: int, cfg: ZoeConfig) -> tuple[int, int]:
    """ZoeDepth's 'minimal' keep-aspect resize: scale by whichever of the two target ratios is
    closer to 1, then round each side to a multiple of 32 (numpy rounding, half to even)."""
    sh, sw = cfg.net_size[0] / h, cfg.net_size[1] / w
    if abs(1 - sw) < abs(1 - sh):
        sh = sw
    else:
        sw = sh
    m = cfg.multiple_of
    return int(np.round(sh * h / m) * m), int(np.round(sw * w / m) * m)


def pad_sizes(h: int, w: int) -> tuple[int, int]:
    """ZoeDepth's reflect padding (fh = fw = 3): int(sqrt(h/2)*3) rows, int(sqrt(w/2)*3) columns."""
    return int(np.sqrt(h / 2) * 3), int(np.sqrt(w / 2) * 3)


class MidasCore(nn.Module):
    """ZoeDepth's wrapper: resize and normalise, then MiDaS; `core` is the MiDaS network."""

    def __init__(self, cfg: ZoeConfig):
        super().__init__()
        self.cfg = cfg
        self.core = MidasDPT(cfg.beit, cfg.dpt)

    def forward(self, x: torch.Tensor) -> dict:
        h, w = net_input_size(x.shape[2], x.shape[3], self.cfg)
        x = F.interpolate(x, (h, w), mode="bilinear", align_corners=True)
        return self.core((x - 0.5) / 0.5)


class ZoeDepthN(nn.Module):
    """forward(x): x (B,3,H,W) RGB in [0,1] -> metric depth (B,1,h,w) at the network size."""

    def __init__(self, cfg: ZoeConfig | None = None):
        super().__init__()
        cfg = cfg or ZoeConfig()
        self.cfg = cfg
        f, e = cfg.dpt.features, cfg.bin_embedding_dim
        self.core = MidasCore(cfg)
        self.conv2 = nn.Conv2d(f, f, 1)
        self.seed_bin_regressor = SeedBinRegressor(f, cfg.n_bins, cfg.seed_hidden)
        self.seed_projector = Projector(f, e, cfg.projector_hidden)
        self.projectors = nn.ModuleList(Projector(f, e, cfg.projector_hidden) for _ in cfg.n_attractors)
        self.attractors = nn.ModuleList(Attractor(e, n, cfg.attractor_hidden) for n in cfg.n_attractors)
        self.conditional_log_binomial = ConditionalLogBinomial(cfg.dpt.head_features + 1, e, cfg.n_bins,
                                                               cfg.min_temp, cfg.max_temp)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        mid = self.core(x)
        # The bin head runs in float32 even under bf16 autocast: its output is a probability-weighted
        # sum of bin centres in metres, where bf16's 3 significant digits would show directly.
        with float32_region(x.device.type):
            bottleneck = self.conv2(mid["l4_rn"].float())
            centres = self.seed_bin_regressor(bottleneck)
            embedding = self.seed_projector(bottleneck)
            for projector, attractor, feat in zip(self.projectors, self.attractors, mid["fusion"]):
                new_embedding = projector(feat.float())
                centres = attractor(new_embedding, centres, embedding)
                embedding = new_embedding
            last = mid["out_conv"].float()
            rel = F.interpolate(mid["rel_depth"].float().unsqueeze(1), last.shape[2:], mode="bilinear",
                                align_corners=True)
            last = torch.cat([last, rel], dim=1)
            embedding = F.interpolate(embedding, last.shape[2:], mode="bilinear", align_corners=True)
            probs = self.conditional_log_binomial(last, embedding)
            centres = F.interpolate(centres, probs.shape[2:], mode="bilinear", align_corners=True)
            return (probs * centres).sum(dim=1, keepdim=True)


def infer(model: ZoeDepthN, x: torch.Tensor, pad: bool = True, flip: bool = True) -> torch.Tensor:
    """ZoeDepth.infer: x (B,3,H,W) in [0,1] -> (B,1,H,W) metres. The flipped copy runs in the same
    batch as the original (one forward of 2B images)."""
    B, _, H, W = x.shape
    ph, pw = pad_sizes(H, W) if pad else (0, 0)
    batch = torch.cat([x, x.flip(3)]) if flip else x
    if ph or pw:
        batch = F.pad(batch, [pw, pw, ph, ph], mode="reflect")
    out = model(batch).float()
    if out.shape[-2:] != batch.shape[-2:]:
        out = F.interpolate(out, batch.shape[-2:], mode="bicubic", align_corners=False)
    out = out[:, :, ph:ph + H, pw:pw + W]
    if flip:
        out = (out[:B] + out[B:].flip(3)) / 2
    return out


# ---------------------------------------------------------------------------------------------
# checkpoint

_INDEX_KEY = re.compile(r"^core\.core\.pretrained\.model\.blocks\.(\d+)\.attn\.relative_position_index$")


def prepare_state_dict(obj: object, source: str = "checkpoint") -> dict:
    """What ZoeDepth's model_io.load_state_dict does to the file: take obj['model'] when present,
    cut a leading 'module.'. Files written with timm >= 0.9 lack the 24 relative_position_index
    buffers; they are a fixed table of the 24x24 grid, so they are filled in (per block whose bias
    table the file has) and both kinds of file load."""
    entry = "model" if isinstance(obj, Mapping) and "model" in obj else None
    state = state_dict_entry(obj, entry, source)
    state = {(k[len("module."):] if k.startswith("module.") else k): v for k, v in state.items()}
    grid = BeitConfig().grid
    for name in list(state):
        if name.endswith(".attn.relative_position_bias_table"):
            index = name.replace("relative_position_bias_table", "relative_position_index")
            if _INDEX_KEY.match(index) and index not in state:
                state[index] = relative_position_index(grid, grid)
    return state


@register_checkpoint("zoedepth")
def zoedepth_spec() -> CheckpointSpec:
    return CheckpointSpec(name="zoedepth", build=ZoeDepthN, prepare=prepare_state_dict,
                          description="ZoeDepth ZoeD_N (ZoeD_M12_N.pt): MiDaS BEiT-L/16-384 + metric bins head")


def load_zoedepth(path: str | Path, device: str | torch.device = "cpu", cfg: ZoeConfig | None = None) -> ZoeDepthN:
    """The model (full size unless cfg says otherwise) with the file's weights; every key must
    match, or the error names each one."""
    return load_module(lambda: ZoeDepthN(cfg), zoedepth_spec(), read_checkpoint(path), str(path), device)


class ZoeDepthBackend(DepthBackend):
    """ZoeD_N behind the depth interface. bf16 runs the BEiT and DPT decoder under autocast (CPU or
    CUDA); the bin head stays float32."""

    name = "zoedepth"

    def __init__(self, model: ZoeDepthN, device: str | torch.device = "cpu", bf16: bool = False,
                 pad: bool = True, flip: bool = True):
        self.model = model.to(device).eval()
        self.device = torch.device(device)
        self.bf16, self.pad, self.flip = bf16, pad, flip
        self.valid_range = (model.cfg.min_depth, model.cfg.max_depth)

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str = "cpu", **kwargs) -> ZoeDepthBackend:
        return cls(load_zoedepth(path, device), device=device, **kwargs)

    @torch.inference_mode()
    def predict(self, images, frame_ids=None) -> np.ndarray:
        images = check_images(images)
        x = torch.from_numpy(np.ascontiguousarray(images)).to(self.device)
        x = x.permute(0, 3, 1, 2).float() / 255.0
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.bf16):
            depth = infer(self.model, x, pad=self.pad, flip=self.flip)
        return depth[:, 0].float().cpu().numpy()
