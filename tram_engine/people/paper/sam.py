"""Segment Anything ViT-H (`sam_vit_h_4b8939.pth`) as TRAM uses it: one box prompt per detected
person, the single-mask output, thresholded at logit 0.

Our own port of the official model and of `SamPredictor`'s pre- and postprocessing, under the
official parameter names, so the released file loads strictly with no renaming. The package itself
is not a dependency: importing it imports torchvision, whose compiled ops do not load beside our
torch build.

Preprocessing as the predictor does it: the RGB frame resized so its longest side is 1024 with
PIL's bilinear filter (the predictor goes through torchvision's PIL path; `pil_bilinear_resize`
reproduces it bit for bit), normalised with the ImageNet mean/std in 0..255, zero-padded at the
bottom and right to 1024 x 1024. Boxes are scaled into the resized frame. Postprocessing: the
256 x 256 logits upsampled bilinearly to 1024, cropped to the resized image, upsampled to the
source size, then > 0.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ...models.checkpoint import CheckpointSpec, load_module, read_checkpoint, register_checkpoint, state_dict_entry
from ...models.windowed_vit import SAM_MLP_NAMES, LayerNorm2d, PatchEmbed, WindowedBlock

PIXEL_MEAN = (123.675, 116.28, 103.53)
PIXEL_STD = (58.395, 57.12, 57.375)
MASK_THRESHOLD = 0.0
PRECISIONS = {"fp32": None, "bf16": torch.bfloat16, "fp16": torch.float16}


@dataclass(frozen=True)
class SamConfig:
    """Defaults are SAM ViT-H (build_sam_vit_h); `tiny()` is the same architecture, small."""
    embed_dim: int = 1280
    depth: int = 32
    heads: int = 16
    window_size: int = 14
    global_blocks: tuple[int, ...] = (7, 15, 23, 31)
    img_size: int = 1024
    patch_size: int = 16
    mlp_ratio: float = 4.0
    prompt_dim: int = 256             # the neck's output channels and the decoder's width
    mask_in_chans: int = 16
    decoder_depth: int = 2
    decoder_heads: int = 8
    decoder_mlp_dim: int = 2048
    attention_downsample: int = 2
    multimask_outputs: int = 3        # plus the single-mask token, which comes first
    iou_head_depth: int = 3
    iou_head_hidden: int = 256

    @property
    def grid(self) -> int:
        return self.img_size // self.patch_size

    @classmethod
    def tiny(cls) -> SamConfig:
        # a 6 x 6 token grid with 4 x 4 windows, so the windows need padding as at full size (64 / 14)
        return cls(embed_dim=16, depth=2, heads=2, window_size=4, global_blocks=(1,), img_size=48, patch_size=8,
                   prompt_dim=16, mask_in_chans=4, decoder_heads=2, decoder_mlp_dim=32, iou_head_hidden=16)


class ImageEncoder(nn.Module):
    """ViT on a channels-last token grid (absolute position embedding, windowed blocks with
    global ones between), then a 1x1 + 3x3 conv neck to the prompt width: (B, 3, S, S) ->
    (B, prompt_dim, S/16, S/16)."""

    def __init__(self, cfg: SamConfig):
        super().__init__()
        g = cfg.grid
        self.patch_embed = PatchEmbed(cfg.embed_dim, cfg.patch_size)
        self.pos_embed = nn.Parameter(torch.zeros(1, g, g, cfg.embed_dim))
        self.blocks = nn.ModuleList(
            WindowedBlock(cfg.embed_dim, cfg.heads, cfg.mlp_ratio, 0 if i in cfg.global_blocks else cfg.window_size,
                          input_size=(g, g), mlp_names=SAM_MLP_NAMES, norm_eps=1e-6)
            for i in range(cfg.depth))
        self.neck = nn.Sequential(
            nn.Conv2d(cfg.embed_dim, cfg.prompt_dim, kernel_size=1, bias=False),
            LayerNorm2d(cfg.prompt_dim),
            nn.Conv2d(cfg.prompt_dim, cfg.prompt_dim, kernel_size=3, padding=1, bias=False),
            LayerNorm2d(cfg.prompt_dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.patch_embed(x) + self.pos_embed
        for block in self.blocks:
            x = block(x)
        return self.neck(x.permute(0, 3, 1, 2))


class RandomFourierEncoding(nn.Module):
    """Positions in [0, 1]^2 -> [sin, cos](2 pi (2p - 1) G) with a fixed Gaussian G (2, dim / 2)."""

    def __init__(self, half_dim: int):
        super().__init__()
        self.register_buffer("positional_encoding_gaussian_matrix", torch.randn(2, half_dim))

    def encode(self, unit_xy: torch.Tensor) -> torch.Tensor:
        gaussian = self.positional_encoding_gaussian_matrix
        angles = 2 * math.pi * ((2 * unit_xy.to(gaussian.dtype) - 1) @ gaussian)
        return torch.cat([torch.sin(angles), torch.cos(angles)], dim=-1)

    def grid(self, h: int, w: int) -> torch.Tensor:
        """(dim, h, w): the encoding of every cell centre of an h x w grid."""
        device = self.positional_encoding_gaussian_matrix.device
        ys = (torch.arange(h, device=device, dtype=torch.float32) + 0.5) / h
        xs = (torch.arange(w, device=device, dtype=torch.float32) + 0.5) / w
        xy = torch.stack(torch.meshgrid(xs, ys, indexing="xy"), dim=-1)
        return self.encode(xy).permute(2, 0, 1)


class PromptEncoder(nn.Module):
    """Box prompts to two sparse tokens, and the dense 'no mask' embedding.

    The point labels' embeddings (0, 1), `not_a_point_embed` and `mask_downscaling` belong to the
    official layout (point and mask prompts) and are loaded, but TRAM prompts with boxes only.
    """

    def __init__(self, cfg: SamConfig):
        super().__init__()
        dim, chans = cfg.prompt_dim, cfg.mask_in_chans
        self.image_size = cfg.img_size
        self.grid_size = cfg.grid
        self.pe_layer = RandomFourierEncoding(dim // 2)
        # 0/1: background/foreground point, 2/3: a box's top-left/bottom-right corner
        self.point_embeddings = nn.ModuleList(nn.Embedding(1, dim) for _ in range(4))
        self.not_a_point_embed = nn.Embedding(1, dim)
        self.mask_downscaling = nn.Sequential(
            nn.Conv2d(1, chans // 4, kernel_size=2, stride=2), LayerNorm2d(chans // 4), nn.GELU(),
            nn.Conv2d(chans // 4, chans, kernel_size=2, stride=2), LayerNorm2d(chans), nn.GELU(),
            nn.Conv2d(chans, dim, kernel_size=1))
        self.no_mask_embed = nn.Embedding(1, dim)

    def embed_boxes(self, boxes: torch.Tensor) -> torch.Tensor:
        """(N, 4) x1, y1, x2, y2 in the padded input frame -> (N, 2, dim): each corner's pixel centre
        encoded, plus its corner embedding."""
        corners = (boxes + 0.5).reshape(-1, 2, 2) / self.image_size
        tokens = self.pe_layer.encode(corners)
        return tokens + torch.cat([self.point_embeddings[2].weight, self.point_embeddings[3].weight])

    def dense_embedding(self, n: int) -> torch.Tensor:
        return self.no_mask_embed.weight.reshape(1, -1, 1, 1).expand(n, -1, self.grid_size, self.grid_size)

    def dense_pe(self) -> torch.Tensor:
        return self.pe_layer.grid(self.grid_size, self.grid_size)[None]


class Attention(nn.Module):
    """Multi-head attention with q/k/v projected down to dim / downsample (the cross attentions)."""

    def __init__(self, dim: int, heads: int, downsample: int = 1):
        super().__init__()
        inner = dim // downsample
        self.heads = heads
        self.q_proj = nn.Linear(dim, inner)
        self.k_proj = nn.Linear(dim, inner)
        self.v_proj = nn.Linear(dim, inner)
        self.out_proj = nn.Linear(inner, dim)

    def forward(self, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        def heads(x):
            return x.reshape(x.shape[0], x.shape[1], self.heads, -1).transpose(1, 2)

        out = F.scaled_dot_product_attention(heads(self.q_proj(q)), heads(self.k_proj(k)), heads(self.v_proj(v)))
        return self.out_proj(out.transpose(1, 2).flatten(2))


class ReluMlp(nn.Module):
    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.lin1 = nn.Linear(dim, hidden)
        self.lin2 = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.lin2(F.relu(self.lin1(x)))


class TwoWayBlock(nn.Module):
    """Tokens attend to themselves, then to the image, an MLP, then the image attends to the tokens;
    post-norm after each. Positional encodings are re-added to queries and keys at every attention
    (the first block's self-attention has none: it runs on the raw prompt tokens, no residual)."""

    def __init__(self, dim: int, heads: int, mlp_dim: int, downsample: int, first: bool):
        super().__init__()
        self.first = first
        self.self_attn = Attention(dim, heads)
        self.norm1 = nn.LayerNorm(dim)
        self.cross_attn_token_to_image = Attention(dim, heads, downsample)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = ReluMlp(dim, mlp_dim)
        self.norm3 = nn.LayerNorm(dim)
        self.norm4 = nn.LayerNorm(dim)
        self.cross_attn_image_to_token = Attention(dim, heads, downsample)

    def forward(self, tokens, image, token_pe, image_pe):
        if self.first:
            tokens = self.self_attn(tokens, tokens, tokens)
        else:
            q = tokens + token_pe
            tokens = tokens + self.self_attn(q, q, tokens)
        tokens = self.norm1(tokens)
        tokens = self.norm2(tokens + self.cross_attn_token_to_image(tokens + token_pe, image + image_pe, image))
        tokens = self.norm3(tokens + self.mlp(tokens))
        image = self.norm4(image + self.cross_attn_image_to_token(image + image_pe, tokens + token_pe, tokens))
        return tokens, image


class TwoWayTransformer(nn.Module):
    def __init__(self, cfg: SamConfig):
        super().__init__()
        dim = cfg.prompt_dim
        self.layers = nn.ModuleList(
            TwoWayBlock(dim, cfg.decoder_heads, cfg.decoder_mlp_dim, cfg.attention_downsample, first=i == 0)
            for i in range(cfg.decoder_depth))
        self.final_attn_token_to_image = Attention(dim, cfg.decoder_heads, cfg.attention_downsample)
        self.norm_final_attn = nn.LayerNorm(dim)

    def forward(self, image: torch.Tensor, image_pe: torch.Tensor, tokens: torch.Tensor):
        """image, image_pe (B, C, h, w); tokens (B, T, C) -> tokens (B, T, C), image (B, h*w, C)."""
        image = image.flatten(2).transpose(1, 2)
        image_pe = image_pe.flatten(2).transpose(1, 2)
        token_pe, queries = tokens, tokens
        for layer in self.layers:
            queries, image = layer(queries, image, token_pe, image_pe)
        queries = queries + self.final_attn_token_to_image(queries + token_pe, image + image_pe, image)
        return self.norm_final_attn(queries), image


class Mlp(nn.Module):
    """`depth` linear layers with ReLU between (the hypernetworks and the IoU head)."""

    def __init__(self, dim: int, hidden: int, out: int, depth: int):
        super().__init__()
        sizes = [dim] + [hidden] * (depth - 1) + [out]
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(sizes[:-1], sizes[1:]))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for layer in self.layers[:-1]:
            x = F.relu(layer(x))
        return self.layers[-1](x)


class MaskDecoder(nn.Module):
    """Output tokens [IoU, mask 0 (single-mask output), masks 1..3 (multimask)] plus the prompt
    tokens through the two-way transformer; each mask token's hypernetwork weights the 4x
    upscaled image features into a mask."""

    def __init__(self, cfg: SamConfig):
        super().__init__()
        dim = cfg.prompt_dim
        self.num_mask_tokens = cfg.multimask_outputs + 1
        self.transformer = TwoWayTransformer(cfg)
        self.iou_token = nn.Embedding(1, dim)
        self.mask_tokens = nn.Embedding(self.num_mask_tokens, dim)
        self.output_upscaling = nn.Sequential(
            nn.ConvTranspose2d(dim, dim // 4, kernel_size=2, stride=2), LayerNorm2d(dim // 4), nn.GELU(),
            nn.ConvTranspose2d(dim // 4, dim // 8, kernel_size=2, stride=2), nn.GELU())
        self.output_hypernetworks_mlps = nn.ModuleList(Mlp(dim, dim, dim // 8, 3) for _ in range(self.num_mask_tokens))
        self.iou_prediction_head = Mlp(dim, cfg.iou_head_hidden, self.num_mask_tokens, cfg.iou_head_depth)

    def forward(self, image_embedding: torch.Tensor, image_pe: torch.Tensor, sparse: torch.Tensor,
                dense: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """image_embedding, image_pe (1, C, h, w); sparse (N, T, C); dense (N, C, h, w) ->
        mask logits (N, 4, 4h, 4w) and IoU predictions (N, 4), every mask token's."""
        n = sparse.shape[0]
        output_tokens = torch.cat([self.iou_token.weight, self.mask_tokens.weight])
        tokens = torch.cat([output_tokens[None].expand(n, -1, -1), sparse], dim=1)
        image = image_embedding.expand(n, -1, -1, -1) + dense
        b, c, h, w = image.shape
        tokens, image = self.transformer(image, image_pe.expand(n, -1, -1, -1), tokens)
        mask_tokens = tokens[:, 1:1 + self.num_mask_tokens]
        upscaled = self.output_upscaling(image.transpose(1, 2).reshape(b, c, h, w))
        weights = torch.stack([mlp(mask_tokens[:, i]) for i, mlp in enumerate(self.output_hypernetworks_mlps)], 1)
        masks = (weights @ upscaled.flatten(2)).reshape(b, self.num_mask_tokens, *upscaled.shape[2:])
        return masks, self.iou_prediction_head(tokens[:, 0])


class SamModel(nn.Module):
    """image_encoder / prompt_encoder / mask_decoder under the official names. The pixel statistics
    are not in the file (non-persistent buffers in the official model): constants here, so a model
    built on the meta device and given the file's tensors has them too."""

    def __init__(self, cfg: SamConfig | None = None):
        super().__init__()
        self.cfg = cfg or SamConfig()
        self.image_encoder = ImageEncoder(self.cfg)
        self.prompt_encoder = PromptEncoder(self.cfg)
        self.mask_decoder = MaskDecoder(self.cfg)

    def preprocess(self, resized: torch.Tensor) -> torch.Tensor:
        """(3, h, w) RGB 0..255, longest side img_size -> (1, 3, S, S) normalised, zero-padded after
        normalising (bottom and right)."""
        mean = torch.tensor(PIXEL_MEAN, device=resized.device).view(-1, 1, 1)
        std = torch.tensor(PIXEL_STD, device=resized.device).view(-1, 1, 1)
        x = (resized.float() - mean) / std
        size = self.cfg.img_size
        return F.pad(x, (0, size - x.shape[-1], 0, size - x.shape[-2]))[None]

    def low_res_masks(self, image_embedding: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
        """boxes (N, 4) in the resized frame -> (N, 1, 4h, 4w) logits of the single-mask output."""
        sparse = self.prompt_encoder.embed_boxes(boxes)
        dense = self.prompt_encoder.dense_embedding(len(boxes))
        masks, _ = self.mask_decoder(image_embedding, self.prompt_encoder.dense_pe(), sparse, dense)
        return masks[:, :1]   # multimask_output=False: the first mask token

    def postprocess_masks(self, logits: torch.Tensor, input_size: tuple[int, int],
                          original_size: tuple[int, int]) -> torch.Tensor:
        size = self.cfg.img_size
        logits = F.interpolate(logits.float(), (size, size), mode="bilinear", align_corners=False)
        logits = logits[..., :input_size[0], :input_size[1]]
        return F.interpolate(logits, tuple(original_size), mode="bilinear", align_corners=False)


def build_sam(config: SamConfig | None = None) -> SamModel:
    return SamModel(config)


def longest_side_shape(h: int, w: int, long_side: int) -> tuple[int, int]:
    """The predictor's resized (h, w): scaled so the longer side is `long_side`, rounded half up."""
    scale = long_side / max(h, w)
    return int(h * scale + 0.5), int(w * scale + 0.5)


_PIL_PRECISION_BITS = 22     # Pillow's fixed point for 8-bit images: 32 - 8 - 2 bits


def _pil_taps(in_size: int, out_size: int) -> tuple[np.ndarray, np.ndarray]:
    """Pillow's bilinear (triangle) filter taps along one axis: source indices (out, k) and
    fixed-point weights (out, k), in the order and rounding Pillow computes them."""
    scale = in_size / out_size
    filter_scale = max(scale, 1.0)     # shrinking widens the triangle: antialiasing
    support = filter_scale
    ksize = int(math.ceil(support)) * 2 + 1
    centres = (np.arange(out_size) + 0.5) * scale
    first = np.maximum((centres - support + 0.5).astype(np.int64), 0)
    count = np.minimum((centres + support + 0.5).astype(np.int64), in_size) - first
    taps = np.arange(ksize)
    index = first[:, None] + taps
    weights = np.maximum(1.0 - np.abs((index - centres[:, None] + 0.5) * (1.0 / filter_scale)), 0.0)
    weights[taps[None, :] >= count[:, None]] = 0.0
    total = np.zeros(out_size)
    for k in range(ksize):            # summed left to right, as Pillow does
        total += weights[:, k]
    weights /= total[:, None]
    scaled = weights * (1 << _PIL_PRECISION_BITS)
    fixed = np.where(scaled < 0, np.trunc(scaled - 0.5), np.trunc(scaled + 0.5)).astype(np.int64)
    return np.minimum(index, in_size - 1), fixed


def _pil_pass(image: torch.Tensor, out_size: int, dim: int) -> torch.Tensor:
    index, fixed = (torch.from_numpy(a).to(image.device) for a in _pil_taps(image.shape[dim], out_size))
    shape = [1] * image.ndim
    shape[dim] = out_size
    # integer arithmetic, exact on any device; int32 holds it: one output's weights sum to about
    # 2**22, times 255, plus the rounding half
    acc = torch.full((), 1 << (_PIL_PRECISION_BITS - 1), dtype=torch.int32, device=image.device)
    for k in range(index.shape[1]):
        acc = acc + image.index_select(dim, index[:, k]).int() * fixed[:, k].int().reshape(shape)
    return (acc >> _PIL_PRECISION_BITS).clamp_(0, 255).to(torch.uint8)


def pil_bilinear_resize(image: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """uint8 (H, W[, C]) resized to size (h, w) exactly as PIL's Image.resize(BILINEAR): separable
    fixed-point passes, horizontal first, each rounded to uint8."""
    if image.dtype != torch.uint8:
        raise ValueError(f"expected a uint8 image, got {image.dtype}")
    if size[1] != image.shape[1]:
        image = _pil_pass(image, size[1], dim=1)
    if size[0] != image.shape[0]:
        image = _pil_pass(image, size[0], dim=0)
    return image


def prepare_state_dict(obj: object) -> dict:
    """The official loader: the file is a plain state_dict, loaded strictly without renaming."""
    return state_dict_entry(obj, None, "SAM checkpoint")


@register_checkpoint("sam")
def sam_spec(config: SamConfig | None = None) -> CheckpointSpec:
    return CheckpointSpec("sam", lambda: SamModel(config), prepare_state_dict,
                          description="Segment Anything ViT-H (sam_vit_h_4b8939.pth), box prompts")


def _autocast(device: torch.device, precision: str):
    if PRECISIONS[precision] is None:
        return contextlib.nullcontext()
    return torch.autocast(device_type=device.type, dtype=PRECISIONS[precision])


class SamSegmenter:
    """One mask per box on an RGB frame: the image embedding once per frame, all boxes batched.
    Reduced precision runs the networks under autocast (TRAM runs SAM under CUDA fp16 autocast);
    the mask upsampling and threshold are float32."""

    def __init__(self, model: SamModel, device: str | torch.device = "cpu", precision: str = "fp32"):
        self.device = torch.device(device)
        if precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, not {precision!r}")
        self.model = model.to(self.device).eval()
        self.precision = precision

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str | torch.device = "cpu", precision: str = "fp32",
                        config: SamConfig | None = None) -> SamSegmenter:
        model = load_module(lambda: SamModel(config), sam_spec(config), read_checkpoint(path), str(path), device)
        return cls(model, device, precision)

    @torch.no_grad()
    def segment(self, rgb: np.ndarray, boxes: np.ndarray) -> np.ndarray:
        """rgb (H, W, 3) uint8; boxes (N, 4) x1, y1, x2, y2 in source pixels -> (N, H, W) bool."""
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"expected an (H, W, 3) uint8 RGB image, got {rgb.shape} {rgb.dtype}")
        boxes = np.asarray(boxes, np.float32).reshape(-1, 4)
        H, W = rgb.shape[:2]
        if len(boxes) == 0:
            return np.zeros((0, H, W), bool)
        size = self.model.cfg.img_size
        h, w = longest_side_shape(H, W, size)
        resized = pil_bilinear_resize(torch.from_numpy(np.ascontiguousarray(rgb)).to(self.device), (h, w))
        image = self.model.preprocess(resized.permute(2, 0, 1))
        # the predictor scales boxes in float32 by the resized/source ratio of each axis
        scaled = torch.from_numpy(boxes).to(self.device) * torch.tensor([w / W, h / H, w / W, h / H],
                                                                        device=self.device)
        with _autocast(self.device, self.precision):
            embedding = self.model.image_encoder(image)
            logits = self.model.low_res_masks(embedding, scaled)
        masks = self.model.postprocess_masks(logits, (h, w), (H, W))[:, 0] > MASK_THRESHOLD
        return masks.cpu().numpy()
