"""DEVA's propagation network (the file `DEVA-propagation.pth`), as TRAM builds it.

Module names and shapes follow the released file (420 keys; see
../shared/docs/checkpoints/deva_propagation_state_dict.json). TRAM passes no model-size flags, so the
sizes are DEVA's defaults: key_dim 64, value_dim 512, pix_feat_dim 512. The parts:

* pixel encoder: ResNet-50 stem and layers 1-3 (strides 4, 8, 16), then two 1x1 projections of the
  stride-16 features: one for the decoder's skip input, one for the memory key.
* key projection: key, shrinkage (d^2 + 1) and selection (sigmoid) from the projected features.
* mask encoder: a ResNet-18 (stem and layers 1-3) on [image, object mask] (4 channels), fused with
  the image features into the object's memory value, and a GRU-like update of its sensory memory.
* mask decoder: memory read-out plus the compressed [sensory, last mask], fused with the image
  features, upsampled twice with skip connections to stride 4, a 3x3 conv to one logit per object;
  the sensory memory is updated from all three scales.

Objects are a group axis: features of shape (batch, objects, channels, h, w). Every layer after the
image encoder works on each object alone, so processing objects in chunks gives the same numbers.
`DevaTracker` (deva_track.py) runs this network as TRAM does.
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from ...models.checkpoint import CheckpointSpec, load_module, read_checkpoint, register_checkpoint, state_dict_entry


@dataclass(frozen=True)
class DevaConfig:
    key_dim: int = 64
    value_dim: int = 512                      # also the sensory memory's width
    pix_feat_dim: int = 512                   # the stride-16 projections
    pixel_planes: tuple = (64, 128, 256)      # ResNet-50 layers 1-3 (bottleneck widths; outputs are 4x)
    pixel_blocks: tuple = (3, 4, 6)
    mask_planes: tuple = (64, 128, 256)       # ResNet-18 layers 1-3
    mask_blocks: tuple = (2, 2, 2)
    decoder_dim: int = 256                    # the stride-8 and stride-4 decoder widths
    sensory_mid_dim: int = 512                # the decoder's sensory-update input width
    cbam_reduction: int = 16

    @property
    def image_dims(self) -> tuple[int, int, int]:
        """Channels of the stride-4, -8 and -16 ResNet-50 features."""
        return tuple(4 * p for p in self.pixel_planes)

    @classmethod
    def tiny(cls) -> DevaConfig:
        """The same architecture at toy widths, for tests."""
        return cls(key_dim=8, value_dim=16, pix_feat_dim=16, pixel_planes=(4, 8, 8), pixel_blocks=(1, 2, 1),
                   mask_planes=(4, 8, 8), mask_blocks=(1, 1, 1), decoder_dim=8, sensory_mid_dim=8, cbam_reduction=4)


PAPER = DevaConfig()


@contextmanager
def full_precision(x: torch.Tensor):
    """Autocast off: DEVA computes the final logits and the object aggregation in float32."""
    with torch.autocast(x.device.type, enabled=False):
        yield


# --- ResNet parts (torchvision layout: stride on the 3x3 conv, BatchNorm after every conv) --------------------

class Bottleneck(nn.Module):
    def __init__(self, inplanes: int, planes: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, stride=stride, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3 = nn.Conv2d(planes, 4 * planes, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(4 * planes)
        self.downsample = None
        if stride != 1 or inplanes != 4 * planes:
            self.downsample = nn.Sequential(nn.Conv2d(inplanes, 4 * planes, 1, stride=stride, bias=False),
                                            nn.BatchNorm2d(4 * planes))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = F.relu(self.bn1(self.conv1(x)))
        out = F.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        return F.relu(out + (x if self.downsample is None else self.downsample(x)))


class BasicBlock(nn.Module):
    def __init__(self, inplanes: int, planes: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.downsample = None
        if stride != 1 or inplanes != planes:
            self.downsample = nn.Sequential(nn.Conv2d(inplanes, planes, 1, stride=stride, bias=False),
                                            nn.BatchNorm2d(planes))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = F.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return F.relu(out + (x if self.downsample is None else self.downsample(x)))


def resnet_layer(block, inplanes: int, planes: int, blocks: int, stride: int) -> tuple[nn.Sequential, int]:
    expansion = 4 if block is Bottleneck else 1
    layers = [block(inplanes, planes, stride)]
    layers += [block(planes * expansion, planes) for _ in range(1, blocks)]
    return nn.Sequential(*layers), planes * expansion


# --- object-group layers -------------------------------------------------------------------------------------

class GroupConv(nn.Conv2d):
    """A conv applied to every object alike: (B, N, C, H, W) -> (B, N, C', H', W')."""

    def forward(self, g: torch.Tensor) -> torch.Tensor:
        out = super().forward(g.flatten(0, 1))
        return out.view(*g.shape[:2], *out.shape[1:])


def resize_groups(g: torch.Tensor, scale: float, mode: str) -> torch.Tensor:
    align = False if mode == "bilinear" else None
    out = F.interpolate(g.flatten(0, 1), scale_factor=scale, mode=mode, align_corners=align)
    return out.view(*g.shape[:2], *out.shape[1:])


def with_image(x: torch.Tensor, g: torch.Tensor, how: str = "cat") -> torch.Tensor:
    """The image features x (B, C, H, W) given to each object of g (B, N, C', H, W)."""
    x = x.unsqueeze(1).expand(-1, g.shape[1], -1, -1, -1)
    return torch.cat([x, g], 2) if how == "cat" else x + g


class GroupResBlock(nn.Module):
    """Pre-activation residual block; a 1x1 conv on the shortcut where the width changes."""

    def __init__(self, in_dim: int, out_dim: int):
        super().__init__()
        self.downsample = GroupConv(in_dim, out_dim, 1) if in_dim != out_dim else None
        self.conv1 = GroupConv(in_dim, out_dim, 3, padding=1)
        self.conv2 = GroupConv(out_dim, out_dim, 3, padding=1)

    def forward(self, g: torch.Tensor) -> torch.Tensor:
        out = self.conv2(F.relu(self.conv1(F.relu(g))))
        return out + (g if self.downsample is None else self.downsample(g))


class ChannelGate(nn.Module):
    def __init__(self, channels: int, reduction: int):
        super().__init__()
        self.mlp = nn.Sequential(nn.Flatten(), nn.Linear(channels, channels // reduction), nn.ReLU(),
                                 nn.Linear(channels // reduction, channels))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        weight = self.mlp(F.adaptive_avg_pool2d(x, 1)) + self.mlp(F.adaptive_max_pool2d(x, 1))
        return x * torch.sigmoid(weight)[:, :, None, None]


class SpatialGate(nn.Module):
    def __init__(self):
        super().__init__()
        self.spatial = nn.ModuleDict({"conv": nn.Conv2d(2, 1, 7, padding=3)})

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        pooled = torch.cat([x.amax(1, keepdim=True), x.mean(1, keepdim=True)], 1)
        return x * torch.sigmoid(self.spatial["conv"](pooled))


class CBAM(nn.Module):
    """Channel attention (average and max pooled, shared MLP), then spatial attention (7x7)."""

    def __init__(self, channels: int, reduction: int):
        super().__init__()
        self.ChannelGate = ChannelGate(channels, reduction)
        self.SpatialGate = SpatialGate()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.SpatialGate(self.ChannelGate(x))


class GroupFusion(nn.Module):
    """[image features, object features] -> residual block, plus its CBAM attention -> residual block."""

    def __init__(self, x_dim: int, g_dim: int, mid_dim: int, out_dim: int, reduction: int):
        super().__init__()
        self.block1 = GroupResBlock(x_dim + g_dim, mid_dim)
        self.attention = CBAM(mid_dim, reduction)
        self.block2 = GroupResBlock(mid_dim, out_dim)

    def forward(self, x: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        g = self.block1(with_image(x, g))
        attended = self.attention(g.flatten(0, 1)).view_as(g)
        return self.block2(g + attended)


def gated_update(values: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
    """DEVA's GRU variant: the candidate is computed before the forget gate is applied to h."""
    forget, update, candidate = values.chunk(3, dim=2)
    return torch.sigmoid(forget) * h * (1 - torch.sigmoid(update)) + torch.sigmoid(update) * torch.tanh(candidate)


class SensoryDeepUpdater(nn.Module):
    def __init__(self, f_dim: int, sensory_dim: int):
        super().__init__()
        self.transform = GroupConv(f_dim + sensory_dim, 3 * sensory_dim, 3, padding=1)

    def forward(self, f: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        return gated_update(self.transform(torch.cat([f, h], 2)), h)


class SensoryUpdater(nn.Module):
    """The decoder's update: the stride-16, -8 and -4 decoder features (the last with its logit),
    area-pooled to stride 16 and summed, then the gated update."""

    def __init__(self, g_dims: tuple, mid_dim: int, sensory_dim: int):
        super().__init__()
        self.g16_conv = GroupConv(g_dims[0], mid_dim, 1)
        self.g8_conv = GroupConv(g_dims[1], mid_dim, 1)
        self.g4_conv = GroupConv(g_dims[2], mid_dim, 1)
        self.transform = GroupConv(mid_dim + sensory_dim, 3 * sensory_dim, 3, padding=1)

    def forward(self, g16: torch.Tensor, g8: torch.Tensor, g4: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        g = (self.g16_conv(g16) + self.g8_conv(resize_groups(g8, 1 / 2, "area"))
             + self.g4_conv(resize_groups(g4, 1 / 4, "area")))
        return gated_update(self.transform(torch.cat([g, h], 2)), h)


class MaskUpsample(nn.Module):
    def __init__(self, up_dim: int, out_dim: int):
        super().__init__()
        self.out_conv = GroupResBlock(up_dim, out_dim)

    def forward(self, skip: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        return self.out_conv(with_image(skip, resize_groups(g, 2, "bilinear"), how="add"))


class DecoderFeatureProcessor(nn.Module):
    def __init__(self, in_dims: tuple, out_dims: tuple):
        super().__init__()
        self.transforms = nn.ModuleList(nn.Conv2d(i, o, 1) for i, o in zip(in_dims, out_dims))

    def forward(self, features) -> list[torch.Tensor]:
        return [conv(f) for conv, f in zip(self.transforms, features)]


class LinearPredictor(nn.Module):
    """Training-only auxiliary head (a per-pixel linear map from the sensory memory); in the file."""

    def __init__(self, in_dim: int, pred_dim: int):
        super().__init__()
        self.projection = GroupConv(in_dim, pred_dim + 1, 1)


# --- the four parts --------------------------------------------------------------------------------------------

class PixelEncoder(nn.Module):
    def __init__(self, cfg: DevaConfig):
        super().__init__()
        stem = cfg.pixel_planes[0]
        self.conv1 = nn.Conv2d(3, stem, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(stem)
        width = stem
        self.res2, width = resnet_layer(Bottleneck, width, cfg.pixel_planes[0], cfg.pixel_blocks[0], 1)
        self.layer2, width = resnet_layer(Bottleneck, width, cfg.pixel_planes[1], cfg.pixel_blocks[1], 2)
        self.layer3, width = resnet_layer(Bottleneck, width, cfg.pixel_planes[2], cfg.pixel_blocks[2], 2)
        self.proj1 = nn.Conv2d(width, cfg.pix_feat_dim, 1)
        self.proj2 = nn.Conv2d(width, cfg.pix_feat_dim, 1)

    def forward(self, image: torch.Tensor):
        x = F.max_pool2d(F.relu(self.bn1(self.conv1(image))), 3, stride=2, padding=1)
        f4 = self.res2(x)
        f8 = self.layer2(f4)
        f16 = self.layer3(f8)
        return (self.proj1(f16), f8, f4), self.proj2(f16)


class KeyProjection(nn.Module):
    def __init__(self, in_dim: int, key_dim: int):
        super().__init__()
        self.key_proj = nn.Conv2d(in_dim, key_dim, 3, padding=1)
        self.d_proj = nn.Conv2d(in_dim, 1, 3, padding=1)
        self.e_proj = nn.Conv2d(in_dim, key_dim, 3, padding=1)

    def forward(self, x: torch.Tensor):
        """key, shrinkage (>= 1: sharpens a memory element's similarities), selection (0..1 per channel)."""
        return self.key_proj(x), self.d_proj(x) ** 2 + 1, torch.sigmoid(self.e_proj(x))


class MaskEncoder(nn.Module):
    def __init__(self, cfg: DevaConfig):
        super().__init__()
        stem = cfg.mask_planes[0]
        self.conv1 = nn.Conv2d(4, stem, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(stem)
        width = stem
        self.layer1, width = resnet_layer(BasicBlock, width, cfg.mask_planes[0], cfg.mask_blocks[0], 1)
        self.layer2, width = resnet_layer(BasicBlock, width, cfg.mask_planes[1], cfg.mask_blocks[1], 2)
        self.layer3, width = resnet_layer(BasicBlock, width, cfg.mask_planes[2], cfg.mask_blocks[2], 2)
        self.fuser = GroupFusion(cfg.pix_feat_dim, width, cfg.value_dim, cfg.value_dim, cfg.cbam_reduction)
        self.sensory_update = SensoryDeepUpdater(cfg.value_dim, cfg.value_dim)

    def forward(self, image: torch.Tensor, f16: torch.Tensor, sensory: torch.Tensor, masks: torch.Tensor):
        """image (1, 3, H, W), f16 (1, C, H/16, W/16), sensory (1, N, Cv, H/16, W/16), masks (1, N, H, W)
        -> memory values and the updated sensory memory, both (1, N, Cv, H/16, W/16)."""
        g = with_image(image, masks.unsqueeze(2)).flatten(0, 1)
        g = F.relu(F.max_pool2d(self.bn1(self.conv1(g)), 3, stride=2, padding=1))
        g = self.layer3(self.layer2(self.layer1(g)))
        g = self.fuser(f16, g.view(*masks.shape[:2], *g.shape[1:]))
        return g, self.sensory_update(g, sensory)


class MaskDecoder(nn.Module):
    def __init__(self, cfg: DevaConfig):
        super().__init__()
        v, d = cfg.value_dim, cfg.decoder_dim
        f4_dim, f8_dim, _ = cfg.image_dims
        self.fuser = GroupFusion(cfg.pix_feat_dim, v, v, v, cfg.cbam_reduction)
        self.sensory_compress = GroupConv(v + 1, v, 1)
        self.sensory_update = SensoryUpdater((v, d, d + 1), cfg.sensory_mid_dim, v)
        self.decoder_feat_proc = DecoderFeatureProcessor((f8_dim, f4_dim), (v, d))
        self.up_16_8 = MaskUpsample(v, d)
        self.up_8_4 = MaskUpsample(d, d)
        self.pred = nn.Conv2d(d, 1, 3, padding=1)
        self.sensory_linear_pred = LinearPredictor(v, cfg.pix_feat_dim)

    def forward(self, features, readout: torch.Tensor, sensory: torch.Tensor, last_mask: torch.Tensor,
                update_sensory: bool = True):
        """readout and sensory (1, N, Cv, H/16, W/16), last_mask (1, N, 1, H/16, W/16)
        -> (sensory, logits (1, N, H/4, W/4))."""
        f16, f8, f4 = features
        skip8, skip4 = self.decoder_feat_proc([f8, f4])
        p16 = self.fuser(f16, readout + self.sensory_compress(torch.cat([sensory, last_mask], 2)))
        p8 = self.up_16_8(skip8, p16)
        p4 = self.up_8_4(skip4, p8)
        with full_precision(p4):
            logits = self.pred(F.relu(p4.flatten(0, 1).float()))
        logits = logits.view(*p4.shape[:2], 1, *logits.shape[-2:])
        if update_sensory:
            sensory = self.sensory_update(p16, p8, torch.cat([p4, logits], 2), sensory)
        return sensory, logits[:, :, 0]


class DevaNetwork(nn.Module):
    def __init__(self, cfg: DevaConfig | None = None):
        super().__init__()
        cfg = cfg or PAPER
        self.cfg = cfg
        self.pixel_encoder = PixelEncoder(cfg)
        self.mask_encoder = MaskEncoder(cfg)
        self.key_proj = KeyProjection(cfg.pix_feat_dim, cfg.key_dim)
        self.mask_decoder = MaskDecoder(cfg)

    def encode_image(self, image: torch.Tensor) -> dict:
        """image (1, 3, H, W), ImageNet-normalised, H and W multiples of 16 -> features and key terms."""
        features, key_features = self.pixel_encoder(image)
        key, shrinkage, selection = self.key_proj(key_features)
        return {"features": features, "key": key, "shrinkage": shrinkage, "selection": selection}

    def encode_mask(self, image: torch.Tensor, features, sensory: torch.Tensor, masks: torch.Tensor,
                    chunk_size: int = -1):
        """Memory values and deep-updated sensory memory for masks (1, N, H, W), `chunk_size` objects at
        a time (the same numbers, less memory)."""
        values, sensories = [], []
        for i in _chunks(masks.shape[1], chunk_size):
            value, new_sensory = self.mask_encoder(image, features[0], sensory[:, i], masks[:, i])
            values.append(value)
            sensories.append(new_sensory)
        return torch.cat(values, 1), torch.cat(sensories, 1)

    def segment(self, features, readout: torch.Tensor, sensory: torch.Tensor, last_mask: torch.Tensor,
                chunk_size: int = -1, update_sensory: bool = True):
        """-> (sensory, probabilities (1, N + 1, H, W), background first). last_mask (1, N, H, W) is
        the previous frame's object probabilities."""
        last_mask = F.interpolate(last_mask, size=readout.shape[-2:], mode="area").unsqueeze(2)
        sensories, logits = [], []
        for i in _chunks(readout.shape[1], chunk_size):
            new_sensory, chunk_logits = self.mask_decoder(features, readout[:, i], sensory[:, i], last_mask[:, i],
                                                          update_sensory)
            sensories.append(new_sensory)
            logits.append(chunk_logits)
        logits = aggregate(torch.sigmoid(torch.cat(logits, 1)), dim=1)
        with full_precision(logits):
            logits = F.interpolate(logits, scale_factor=4, mode="bilinear", align_corners=False)
            return torch.cat(sensories, 1), torch.softmax(logits, dim=1)


def _chunks(count: int, chunk_size: int) -> list[slice]:
    step = count if chunk_size < 1 else chunk_size
    return [slice(i, i + step) for i in range(0, count, step)]


def aggregate(prob: torch.Tensor, dim: int) -> torch.Tensor:
    """Object probabilities -> logits with a background channel first: background = prod(1 - p), all
    clamped to [1e-7, 1 - 1e-7] (float32)."""
    with full_precision(prob):
        prob = prob.float()
        with_bg = torch.cat([torch.prod(1 - prob, dim=dim, keepdim=True), prob], dim).clamp(1e-7, 1 - 1e-7)
        return torch.log(with_bg / (1 - with_bg))


def build_deva(config: DevaConfig | None = None) -> DevaNetwork:
    return DevaNetwork(config)


def prepare_state_dict(obj) -> dict:
    # DEVA.load_weights: load_state_dict(file) as it is (strict, no prefix edits).
    return state_dict_entry(obj, None, "DEVA checkpoint")


@register_checkpoint("deva")
def deva_spec(config: DevaConfig = PAPER) -> CheckpointSpec:
    return CheckpointSpec(name="deva", build=lambda: DevaNetwork(config), prepare=prepare_state_dict,
                          description="DEVA propagation network (DEVA-propagation.pth): ResNet-50 key encoder, "
                                      "ResNet-18 mask encoder, sensory-memory mask decoder")


def load_deva(path: str | Path, device: str | torch.device = "cpu", config: DevaConfig | None = None) -> DevaNetwork:
    """The network with the file's weights; every key must match, or the error names each one."""
    config = config or PAPER
    return load_module(lambda: DevaNetwork(config), deva_spec(config), read_checkpoint(path), str(path), device)

