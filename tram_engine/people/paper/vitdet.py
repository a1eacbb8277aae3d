"""ViTDet, TRAM's person detector: detectron2's Cascade Mask R-CNN with a ViT-H backbone
(LazyConfig cascade_mask_rcnn_vitdet_h_75ep, weights model_final_f05665.pkl), in plain torch.

Module names and shapes follow the released file (561 keys; see
../shared/docs/checkpoints/vitdet_h_cascade_state_dict.json). Inference follows detectron2 at
TRAM's settings (tram-facts §1.2):

* input: RGB (the config's input_format), resized by ResizeShortestEdge(1024, max 1024) with
  PIL's bilinear filter, normalised with the ImageNet RGB mean/std, zero-padded bottom/right to
  1024 x 1024 (the pyramid's square_pad);
* ViT-H (window 14 except blocks 7/15/23/31, decomposed relative positions, the 14 x 14
  pretraining position embedding resized bicubically) -> simple feature pyramid p2..p5 plus a
  stride-2 max pool for p6;
* RPN: 3 anchors (sizes 32..512, aspect 0.5/1/2, offset 0), two 3x3 convs, per level the 1000
  best logits, clipped, empty boxes dropped, NMS 0.7 per level, the 1000 best overall;
* three cascade stages (ROIAlignV2 7x7 from p2..p5, 4 conv + 1 fc head with LayerNorm,
  class-agnostic deltas with weights (10,10,5,5), (20,20,10,10), (30,30,15,15)); each stage
  refines the previous one's clipped boxes; scores are the mean of the three softmaxes, boxes
  the last stage's; per class score > 0.25, NMS 0.5, the best 100 over all classes;
* boxes scaled back to the source image and clipped; TRAM keeps person (class 0) boxes with
  score > 0.25, sorted by area (largest first), and drops those with max(w, h) <= 100 px.

The mask head is built so every key of the file loads, but never run: SAM makes the masks.
"""

from __future__ import annotations

import math
import pickle
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ...models.checkpoint import CheckpointError, CheckpointSpec, load_module, read_checkpoint, register_checkpoint
from ...models.windowed_vit import VITDET_MLP_NAMES, LayerNorm2d, PatchEmbed, WindowedBlock, abs_pos_grid
from .roi import batched_nms, roi_align

PERSON = 0
PRECISIONS = {"fp32": None, "fp16": torch.float16, "bf16": torch.bfloat16}


@dataclass(frozen=True)
class ViTDetConfig:
    embed_dim: int = 1280
    depth: int = 32
    heads: int = 16
    mlp_ratio: float = 4.0
    patch_size: int = 16
    image_size: int = 1024                 # ResizeShortestEdge target and max, and the square pad
    window_size: int = 14
    global_blocks: tuple[int, ...] = (7, 15, 23, 31)
    pretrain_image_size: int = 224         # the position embedding's grid (plus a class token entry)
    fpn_channels: int = 256
    scale_factors: tuple[float, ...] = (4.0, 2.0, 1.0, 0.5)
    anchor_sizes: tuple[float, ...] = (32, 64, 128, 256, 512)   # one per level p2..p6
    aspect_ratios: tuple[float, ...] = (0.5, 1.0, 2.0)
    anchor_offset: float = 0.0
    rpn_pre_nms_topk: int = 1000           # per level, at test time
    rpn_post_nms_topk: int = 1000
    rpn_nms_thresh: float = 0.7
    box_conv_dims: tuple[int, ...] = (256, 256, 256, 256)
    box_fc_dim: int = 1024
    mask_conv_dims: tuple[int, ...] = (256, 256, 256, 256)
    mask_deconv_dim: int = 256
    num_classes: int = 80
    cascade_weights: tuple[tuple[float, float, float, float], ...] = (
        (10.0, 10.0, 5.0, 5.0), (20.0, 20.0, 10.0, 10.0), (30.0, 30.0, 15.0, 15.0))
    box_pooler_size: int = 7
    mask_pooler_size: int = 14
    canonical_box_size: float = 224.0
    canonical_level: int = 4
    test_score_thresh: float = 0.25        # TRAM sets it on all three predictors; the last one filters
    test_nms_thresh: float = 0.5
    detections_per_image: int = 100
    pixel_mean: tuple[float, float, float] = (123.675, 116.28, 103.53)   # RGB, 0..255
    pixel_std: tuple[float, float, float] = (58.395, 57.12, 57.375)

    @classmethod
    def tiny(cls) -> ViTDetConfig:
        """The same architecture at toy widths on 128 px images, for tests."""
        return cls(embed_dim=32, depth=4, heads=2, image_size=128, window_size=4, global_blocks=(1, 3),
                   pretrain_image_size=64, fpn_channels=16, box_conv_dims=(16, 16, 16, 16), box_fc_dim=32,
                   mask_conv_dims=(16, 16, 16, 16), mask_deconv_dim=16, num_classes=3)

    @property
    def strides(self) -> tuple[int, ...]:
        """Strides of p2..p5 (from the scale factors) and of p6 (the max pool on p5)."""
        strides = tuple(int(self.patch_size / s) for s in self.scale_factors)
        return strides + (2 * strides[-1],)


PAPER = ViTDetConfig()


class ConvNorm(nn.Conv2d):
    """detectron2's Conv2d wrapper: convolution, then `norm` (LayerNorm here), then an optional ReLU."""

    def __init__(self, in_ch: int, out_ch: int, kernel: int, norm: bool = True, relu: bool = False):
        super().__init__(in_ch, out_ch, kernel, padding=kernel // 2, bias=not norm)
        self.norm = LayerNorm2d(out_ch) if norm else None
        self.relu = relu

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = super().forward(x)
        if self.norm is not None:
            x = self.norm(x)
        return F.relu(x) if self.relu else x


class ViT(nn.Module):
    """detectron2's plain ViT: patches, the pretraining position embedding resized to the grid,
    windowed blocks (global where listed). Output (N, C, H/16, W/16)."""

    def __init__(self, cfg: ViTDetConfig):
        super().__init__()
        grid = cfg.image_size // cfg.patch_size
        self.patch_embed = PatchEmbed(cfg.embed_dim, cfg.patch_size)
        pretrain_grid = cfg.pretrain_image_size // cfg.patch_size
        self.pos_embed = nn.Parameter(torch.zeros(1, pretrain_grid * pretrain_grid + 1, cfg.embed_dim))
        self.blocks = nn.ModuleList(
            WindowedBlock(cfg.embed_dim, cfg.heads, cfg.mlp_ratio,
                          window_size=0 if i in cfg.global_blocks else cfg.window_size,
                          input_size=(grid, grid), mlp_names=VITDET_MLP_NAMES)
            for i in range(cfg.depth))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.patch_embed(x)
        x = x + abs_pos_grid(self.pos_embed, True, x.shape[1:3])
        for block in self.blocks:
            x = block(x)
        return x.permute(0, 3, 1, 2)


class SimpleFeaturePyramid(nn.Module):
    """p2..p5 from the single stride-16 ViT map (transposed convs up, max pool down, each followed
    by a 1x1 and a 3x3 conv with LayerNorm), and p6 = p5 subsampled by 2 (LastLevelMaxPool)."""

    def __init__(self, cfg: ViTDetConfig):
        super().__init__()
        self.net = ViT(cfg)
        dim, out = cfg.embed_dim, cfg.fpn_channels
        self.stage_names = []
        for scale in cfg.scale_factors:
            if scale == 4.0:
                layers = [nn.ConvTranspose2d(dim, dim // 2, 2, stride=2), LayerNorm2d(dim // 2), nn.GELU(),
                          nn.ConvTranspose2d(dim // 2, dim // 4, 2, stride=2)]
                width = dim // 4
            elif scale == 2.0:
                layers, width = [nn.ConvTranspose2d(dim, dim // 2, 2, stride=2)], dim // 2
            elif scale == 1.0:
                layers, width = [], dim
            elif scale == 0.5:
                layers, width = [nn.MaxPool2d(2, stride=2)], dim
            else:
                raise ValueError(f"unsupported pyramid scale {scale}")
            layers += [ConvNorm(width, out, 1), ConvNorm(out, out, 3)]
            name = f"simfp_{int(math.log2(cfg.patch_size / scale))}"
            self.add_module(name, nn.Sequential(*layers))
            self.stage_names.append(name)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """(N, 3, S, S) normalised images -> [p2, p3, p4, p5, p6]."""
        top = self.net(x)
        levels = [getattr(self, name)(top) for name in self.stage_names]
        return levels + [F.max_pool2d(levels[-1], kernel_size=1, stride=2)]


class RPNHead(nn.Module):
    """StandardRPNHead with conv_dims [-1, -1]: two 3x3 convs with ReLU shared over levels, then
    per anchor an objectness logit and 4 deltas."""

    def __init__(self, channels: int, anchors: int):
        super().__init__()
        self.conv = nn.Sequential()
        for k in range(2):
            self.conv.add_module(f"conv{k}", ConvNorm(channels, channels, 3, norm=False, relu=True))
        self.objectness_logits = nn.Conv2d(channels, anchors, 1)
        self.anchor_deltas = nn.Conv2d(channels, anchors * 4, 1)

    def forward(self, features: list[torch.Tensor]):
        out = []
        for x in features:
            t = self.conv(x)
            out.append((self.objectness_logits(t), self.anchor_deltas(t)))
        return out


class RPN(nn.Module):
    def __init__(self, cfg: ViTDetConfig):
        super().__init__()
        self.cfg = cfg
        self.rpn_head = RPNHead(cfg.fpn_channels, len(cfg.aspect_ratios))

    def forward(self, features: list[torch.Tensor], image_hw: tuple[int, int]) -> torch.Tensor:
        """Proposals (R, 4) for one image in input pixels, by decreasing objectness."""
        cfg = self.cfg
        boxes, logits, levels = [], [], []
        for level, (x, (obj, deltas)) in enumerate(zip(features, self.rpn_head(features))):
            anchors = grid_anchors(cell_anchors(cfg.anchor_sizes[level], cfg.aspect_ratios), x.shape[-2:],
                                   cfg.strides[level], cfg.anchor_offset).to(x.device)
            # (1, A, H, W) -> (H * W * A,): location-major, anchors within a location, as the anchors
            obj = obj[0].permute(1, 2, 0).reshape(-1).float()
            deltas = deltas[0].view(-1, 4, *x.shape[-2:]).permute(2, 3, 0, 1).reshape(-1, 4).float()
            top = min(len(obj), cfg.rpn_pre_nms_topk)
            score, index = obj.topk(top)
            boxes.append(apply_deltas(deltas[index], anchors[index], (1.0, 1.0, 1.0, 1.0)))
            logits.append(score)
            levels.append(torch.full((top,), level, dtype=torch.int64, device=x.device))
        boxes, logits, levels = torch.cat(boxes), torch.cat(logits), torch.cat(levels)
        finite = torch.isfinite(boxes).all(dim=1) & torch.isfinite(logits)
        boxes, logits, levels = boxes[finite], logits[finite], levels[finite]
        boxes = clip_boxes(boxes, image_hw)
        nonempty = (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
        boxes, logits, levels = boxes[nonempty], logits[nonempty], levels[nonempty]
        keep = batched_nms(boxes, logits, levels, cfg.rpn_nms_thresh)[:cfg.rpn_post_nms_topk]
        return boxes[keep]


class BoxHead(nn.Module):
    """FastRCNNConvFCHead: 3x3 convs with LayerNorm and ReLU, flatten, one fc with ReLU."""

    def __init__(self, cfg: ViTDetConfig):
        super().__init__()
        channels = cfg.fpn_channels
        for k, dim in enumerate(cfg.box_conv_dims):
            self.add_module(f"conv{k + 1}", ConvNorm(channels, dim, 3, relu=True))
            channels = dim
        self.fc1 = nn.Linear(channels * cfg.box_pooler_size ** 2, cfg.box_fc_dim)
        self.convs = len(cfg.box_conv_dims)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for k in range(self.convs):
            x = getattr(self, f"conv{k + 1}")(x)
        return F.relu(self.fc1(x.flatten(1)))


class BoxPredictor(nn.Module):
    """FastRCNNOutputLayers: K + 1 class logits (background last) and class-agnostic deltas."""

    def __init__(self, cfg: ViTDetConfig):
        super().__init__()
        self.cls_score = nn.Linear(cfg.box_fc_dim, cfg.num_classes + 1)
        self.bbox_pred = nn.Linear(cfg.box_fc_dim, 4)

    def forward(self, x: torch.Tensor):
        return self.cls_score(x), self.bbox_pred(x)


class MaskHead(nn.Module):
    """MaskRCNNConvUpsampleHead (LayerNorm convs, a 2x deconv, per-class 1x1 predictor). Only its
    weights are loaded: TRAM takes the masks from SAM."""

    def __init__(self, cfg: ViTDetConfig):
        super().__init__()
        channels = cfg.fpn_channels
        for k, dim in enumerate(cfg.mask_conv_dims):
            self.add_module(f"mask_fcn{k + 1}", ConvNorm(channels, dim, 3, relu=True))
            channels = dim
        self.deconv = nn.ConvTranspose2d(channels, cfg.mask_deconv_dim, 2, stride=2)
        self.predictor = nn.Conv2d(cfg.mask_deconv_dim, cfg.num_classes, 1)


class CascadeROIHeads(nn.Module):
    def __init__(self, cfg: ViTDetConfig):
        super().__init__()
        self.cfg = cfg
        self.box_head = nn.ModuleList(BoxHead(cfg) for _ in cfg.cascade_weights)
        self.box_predictor = nn.ModuleList(BoxPredictor(cfg) for _ in cfg.cascade_weights)
        self.mask_head = MaskHead(cfg)

    def forward(self, features: list[torch.Tensor], proposals: torch.Tensor, image_hw: tuple[int, int]):
        """features p2..p5, proposals (R, 4) -> (boxes (D, 4), scores (D,), classes (D,)) in input pixels."""
        cfg = self.cfg
        boxes, probs = proposals, []
        for stage, weights in enumerate(cfg.cascade_weights):
            if stage > 0:  # at test time the refined boxes are clipped but never filtered
                boxes = clip_boxes(boxes, image_hw)
            pooled = pool_boxes(features, boxes, cfg)
            logits, deltas = self.box_predictor[stage](self.box_head[stage](pooled))
            probs.append(F.softmax(logits.float(), dim=-1))
            boxes = apply_deltas(deltas.float(), boxes, weights)
        scores = sum(probs) * (1.0 / len(probs))
        return select_detections(boxes, scores, image_hw, cfg)


class ViTDetModel(nn.Module):
    """GeneralizedRCNN(backbone, proposal_generator, roi_heads) on one padded, normalised image."""

    def __init__(self, cfg: ViTDetConfig = PAPER):
        super().__init__()
        self.cfg = cfg
        self.backbone = SimpleFeaturePyramid(cfg)
        self.proposal_generator = RPN(cfg)
        self.roi_heads = CascadeROIHeads(cfg)

    def forward(self, image: torch.Tensor, image_hw: tuple[int, int]):
        """image (1, 3, S, S) normalised and padded; image_hw the resized image inside the pad.
        -> boxes (D, 4) in resized pixels, scores (D,), classes (D,)."""
        features = self.backbone(image)
        proposals = self.proposal_generator(features, image_hw)
        return self.roi_heads(features[:-1], proposals, image_hw)


def build_vitdet(config: ViTDetConfig = PAPER) -> ViTDetModel:
    return ViTDetModel(config)


# --- box maths (detectron2's Box2BoxTransform, anchors, pooler) ---

SCALE_CLAMP = math.log(1000.0 / 16)   # largest dw, dh before exp


def apply_deltas(deltas: torch.Tensor, boxes: torch.Tensor, weights) -> torch.Tensor:
    """Box2BoxTransform.apply_deltas for (R, 4) deltas (dx, dy, dw, dh) on (R, 4) x1y1x2y2 boxes."""
    boxes = boxes.to(deltas.dtype)
    widths, heights = boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]
    ctr_x, ctr_y = boxes[:, 0] + 0.5 * widths, boxes[:, 1] + 0.5 * heights
    wx, wy, ww, wh = weights
    dx, dy = deltas[:, 0] / wx, deltas[:, 1] / wy
    dw = torch.clamp(deltas[:, 2] / ww, max=SCALE_CLAMP)
    dh = torch.clamp(deltas[:, 3] / wh, max=SCALE_CLAMP)
    pred_x, pred_y = dx * widths + ctr_x, dy * heights + ctr_y
    pred_w, pred_h = torch.exp(dw) * widths, torch.exp(dh) * heights
    return torch.stack((pred_x - 0.5 * pred_w, pred_y - 0.5 * pred_h, pred_x + 0.5 * pred_w, pred_y + 0.5 * pred_h),
                       dim=1)


def cell_anchors(size: float, aspect_ratios) -> torch.Tensor:
    """(A, 4) anchors centred on 0 of area size**2 and height / width = each aspect ratio."""
    rows = []
    for ratio in aspect_ratios:
        w = math.sqrt(size ** 2.0 / ratio)
        h = ratio * w
        rows.append([-w / 2.0, -h / 2.0, w / 2.0, h / 2.0])
    return torch.tensor(rows, dtype=torch.float32)


def grid_anchors(cells: torch.Tensor, grid_hw, stride: int, offset: float = 0.0) -> torch.Tensor:
    """(H * W * A, 4): every cell anchor at every location (row-major), shifted by (x, y) * stride."""
    h, w = int(grid_hw[0]), int(grid_hw[1])
    xs = torch.arange(offset * stride, w * stride, step=stride, dtype=torch.float32)
    ys = torch.arange(offset * stride, h * stride, step=stride, dtype=torch.float32)
    shift_y, shift_x = torch.meshgrid(ys, xs, indexing="ij")
    shifts = torch.stack((shift_x.reshape(-1), shift_y.reshape(-1)) * 2, dim=1)
    return (shifts[:, None, :] + cells[None]).reshape(-1, 4)


def clip_boxes(boxes: torch.Tensor, hw: tuple[int, int]) -> torch.Tensor:
    h, w = hw
    return torch.stack((boxes[:, 0].clamp(0, w), boxes[:, 1].clamp(0, h),
                        boxes[:, 2].clamp(0, w), boxes[:, 3].clamp(0, h)), dim=1)


def box_levels(boxes: torch.Tensor, cfg: ViTDetConfig) -> torch.Tensor:
    """Pooled level index (0 = p2) for each box: floor(4 + log2(sqrt(area) / 224)), clamped to p2..p5."""
    min_level, max_level = (int(math.log2(s)) for s in (cfg.strides[0], cfg.strides[len(cfg.scale_factors) - 1]))
    sizes = torch.sqrt((boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1]))
    levels = torch.floor(cfg.canonical_level + torch.log2(sizes / cfg.canonical_box_size + sys.float_info.epsilon))
    return levels.clamp(min=min_level, max=max_level).to(torch.int64) - min_level


def pool_boxes(features: list[torch.Tensor], boxes: torch.Tensor, cfg: ViTDetConfig) -> torch.Tensor:
    """ROIPooler (ROIAlignV2, sampling_ratio 0) over p2..p5: each box from the level its size picks."""
    size = cfg.box_pooler_size
    out = features[0].new_zeros((len(boxes), features[0].shape[1], size, size))
    levels = box_levels(boxes, cfg)
    rois = torch.cat((torch.zeros_like(boxes[:, :1]), boxes), dim=1)
    for level, feature in enumerate(features):
        members = torch.nonzero(levels == level).flatten()
        if len(members):
            out[members] = roi_align(feature, rois[members], (size, size), 1.0 / cfg.strides[level], 0, True)
    return out


def select_detections(boxes: torch.Tensor, scores: torch.Tensor, image_hw, cfg: ViTDetConfig):
    """fast_rcnn_inference_single_image with class-agnostic boxes: drop non-finite rows, clip, keep
    (box, class) pairs above the score threshold, NMS per class, the best N overall."""
    finite = torch.isfinite(boxes).all(dim=1) & torch.isfinite(scores).all(dim=1)
    boxes, scores = clip_boxes(boxes[finite], image_hw), scores[finite, :-1]
    rows, classes = torch.nonzero(scores > cfg.test_score_thresh, as_tuple=True)
    boxes, scores = boxes[rows], scores[rows, classes]
    keep = batched_nms(boxes, scores, classes, cfg.test_nms_thresh)[:cfg.detections_per_image]
    return boxes[keep], scores[keep], classes[keep]


# --- input and output sizes ---

def resized_shape(h: int, w: int, short: int, max_size: int) -> tuple[int, int]:
    """ResizeShortestEdge.get_output_shape: (new_h, new_w)."""
    scale = short * 1.0 / min(h, w)
    new_h, new_w = (short * 1.0, scale * w) if h < w else (scale * h, short * 1.0)
    if max(new_h, new_w) > max_size:
        scale = max_size * 1.0 / max(new_h, new_w)
        new_h, new_w = new_h * scale, new_w * scale
    return int(new_h + 0.5), int(new_w + 0.5)


def resize_rgb(rgb: np.ndarray, size_hw: tuple[int, int]) -> torch.Tensor:
    """uint8 (H, W, 3) -> uint8 (3, h, w) as PIL's bilinear resize (which detectron2 uses for uint8
    images): torch's antialiased bilinear filter on uint8 follows PIL's."""
    x = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1)[None]
    if tuple(size_hw) == tuple(rgb.shape[:2]):
        return x[0]
    return F.interpolate(x, size=tuple(size_hw), mode="bilinear", align_corners=False, antialias=True)[0]


def arrange_boxes(boxes: np.ndarray, min_size: float | None) -> np.ndarray:
    """TRAM's arrange_boxes(mode='size'): largest area first, then boxes with max(w, h) <= min_size dropped."""
    area = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    boxes = boxes[np.argsort(area)[::-1]]
    if min_size is not None:
        keep = np.stack([boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]]).max(axis=0) > min_size
        boxes = boxes[keep]
    return boxes


class ViTDetDetector:
    """TRAM's detection call: person boxes [x1, y1, x2, y2, score] in source pixels."""

    def __init__(self, model: ViTDetModel, device: str | torch.device = "cpu", precision: str = "fp32"):
        if precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, not {precision!r}")
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.cfg = model.cfg
        self.precision = precision

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str = "cpu", precision: str = "fp32") -> ViTDetDetector:
        return cls(load_vitdet(path, device), device=device, precision=precision)

    @torch.inference_mode()
    def raw_detections(self, rgb: np.ndarray):
        """All classes as detectron2 returns them at the source size: boxes (D, 4), scores, classes."""
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"expected an (H, W, 3) uint8 RGB image, got {rgb.shape} {rgb.dtype}")
        cfg = self.cfg
        H, W = rgb.shape[:2]
        h, w = resized_shape(H, W, cfg.image_size, cfg.image_size)
        image = resize_rgb(rgb, (h, w)).to(self.device).float()
        mean = torch.tensor(cfg.pixel_mean, device=self.device)[:, None, None]
        std = torch.tensor(cfg.pixel_std, device=self.device)[:, None, None]
        image = F.pad((image - mean) / std, (0, cfg.image_size - w, 0, cfg.image_size - h))[None]
        dtype = PRECISIONS[self.precision]
        with torch.autocast(self.device.type, dtype=dtype or torch.float32, enabled=dtype is not None):
            boxes, scores, classes = self.model(image, (h, w))
        boxes = boxes.float().clone()
        boxes[:, 0::2] *= W / w
        boxes[:, 1::2] *= H / h
        boxes = clip_boxes(boxes, (H, W))
        nonempty = (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
        return boxes[nonempty].cpu(), scores[nonempty].float().cpu(), classes[nonempty].cpu()

    def detect(self, rgb: np.ndarray, score_thresh: float = 0.25, min_size: float | None = 100) -> np.ndarray:
        """(N, 5) float32 person boxes with score > score_thresh, largest area first, boxes with
        max(w, h) <= min_size dropped (TRAM: thresh 0.25, min_size 100)."""
        boxes, scores, classes = self.raw_detections(rgb)
        person = (classes == PERSON) & (scores > score_thresh)
        found = np.hstack([boxes[person].numpy(), scores[person].numpy()[:, None]]).astype(np.float32)
        return arrange_boxes(found.reshape(-1, 5), min_size)


# --- the released file ---

# What a detectron2 zoo pickle may hold: numpy arrays in (ordered) dicts, plus strings.
_PICKLE_GLOBALS = {
    ("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"), ("numpy._core.multiarray", "scalar"),
    ("numpy", "ndarray"), ("numpy", "dtype"), ("collections", "OrderedDict"),
    ("_codecs", "encode"),   # how protocol 2 stores the arrays' bytes
}


class _ArrayUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        if (module, name) not in _PICKLE_GLOBALS:
            raise pickle.UnpicklingError(f"refused global {module}.{name}: a detectron2 weight file holds only "
                                         "numpy arrays")
        try:
            return super().find_class(module, name)
        except ModuleNotFoundError:  # a file written with numpy 2 read with numpy 1
            return super().find_class(module.replace("numpy._core", "numpy.core"), name)


def read_detectron2_pickle(path: str | Path) -> dict:
    """detectron2's _load_file for '.pkl': pickle with latin1 strings, through an unpickler that
    only rebuilds numpy arrays (no code runs from the file)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        with open(path, "rb") as fh:
            obj = _ArrayUnpickler(fh, encoding="latin1").load()
    except pickle.UnpicklingError as exc:
        raise CheckpointError(f"{path}: {exc}") from exc
    except Exception as exc:  # truncated or not a pickle at all
        raise CheckpointError(f"{path}: not a readable detectron2 pickle ({type(exc).__name__}: {exc})") from exc
    if not isinstance(obj, Mapping):
        raise CheckpointError(f"{path}: expected a dict, found {type(obj).__name__}")
    if "model" not in obj or "__author__" not in obj:
        # detectron2 would then rename Caffe2-style keys by heuristics, which the released file never needs
        raise CheckpointError(f"{path}: not a detectron2 model-zoo pickle (needs 'model' and '__author__' entries; "
                              f"found {sorted(map(str, obj))[:8]})")
    return dict(obj)


def read_vitdet_file(path: str | Path) -> object:
    """detectron2's rule: a '.pkl' file is a pickle, anything else a torch checkpoint."""
    path = Path(path)
    return read_detectron2_pickle(path) if path.suffix == ".pkl" else read_checkpoint(path)


def prepare_state_dict(obj: object, source: str = "checkpoint") -> dict:
    """What DetectionCheckpointer does before load_state_dict: take obj['model'] when present (a
    torch file may also be the bare state_dict), numpy arrays to tensors (dtype kept), and cut
    'module.' when every key has it."""
    state = obj["model"] if isinstance(obj, Mapping) and "model" in obj else obj
    if not isinstance(state, Mapping) or not all(isinstance(k, str) for k in state):
        raise CheckpointError(f"{source}: expected a state_dict (names -> arrays), found {type(state).__name__}")
    tensors = {}
    for name, value in state.items():
        if isinstance(value, np.ndarray):
            value = torch.from_numpy(value)
        if not isinstance(value, torch.Tensor):
            raise CheckpointError(f"{source}: entry {name!r} is a {type(value).__name__}, not an array")
        tensors[name] = value
    if tensors and all(k.startswith("module.") for k in tensors):
        tensors = {k[len("module."):]: v for k, v in tensors.items()}
    return tensors


@register_checkpoint("vitdet")
def vitdet_spec(config: ViTDetConfig = PAPER) -> CheckpointSpec:
    return CheckpointSpec(name="vitdet", build=lambda: ViTDetModel(config), prepare=prepare_state_dict,
                          description="ViTDet Cascade Mask R-CNN ViT-H, COCO (model_final_f05665.pkl)",
                          read=read_vitdet_file)


def load_vitdet(path: str | Path, device: str | torch.device = "cpu", config: ViTDetConfig = PAPER) -> ViTDetModel:
    """The model with the file's weights (a detectron2 .pkl or a torch state_dict); every key must
    match, or the error names each one."""
    return load_module(lambda: ViTDetModel(config), vitdet_spec(config), read_vitdet_file(path), str(path), device)
