"""Box operations of detectron2's R-CNN heads in plain torch: IoU, NMS, batched NMS and ROIAlign.

torchvision's compiled kernels do not load beside this torch build, so these reproduce their
arithmetic with tensor operations (no per-box Python loops):

* NMS is greedy: a box survives unless an earlier (higher-scoring) survivor overlaps it by more
  than the threshold. That rule is a triangular system, keep[j] = not any(keep[i] and
  iou[i, j] > t for i < j); starting from "all kept" and re-applying it reaches its unique
  solution (each pass fixes at least one more leading entry, usually far more), so the result is
  exactly torchvision's. Batched NMS offsets each group's boxes apart as torchvision does on
  CUDA, or runs one NMS per group when there are many boxes.
* ROIAlign samples each output bin on a grid of ceil(roi size / bins) points per axis
  (sampling_ratio 0) with torchvision's bilinear rule (zero outside [-1, size], clamped inside,
  the last row/column repeated) and averages them. Every sample of every ROI is one row of a flat
  table, so ROIs of different sizes need no padding.
"""

from __future__ import annotations

import torch

# torchvision's batched_nms offsets boxes by class (the "coordinate trick") up to this many box
# coordinates on CUDA, where TRAM runs, and runs NMS per class above it.
COORDINATE_TRICK_MAX_NUMEL = 20000
# Samples gathered at once in roi_align (each a row of C feature values).
ROI_ALIGN_CHUNK = 1 << 16


def box_area(boxes: torch.Tensor) -> torch.Tensor:
    return (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])


def pairwise_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(len(a), len(b)) IoU of x1y1x2y2 boxes, as torchvision's NMS kernel computes it (no +1).
    In-place steps: the NMS matrices are millions of entries."""
    ax1, ay1, ax2, ay2 = a.unbind(1)
    bx1, by1, bx2, by2 = b.unbind(1)
    inter = torch.minimum(ax2[:, None], bx2[None]).sub_(torch.maximum(ax1[:, None], bx1[None])).clamp_(min=0)
    inter.mul_(torch.minimum(ay2[:, None], by2[None]).sub_(torch.maximum(ay1[:, None], by1[None])).clamp_(min=0))
    union = (box_area(a)[:, None] + box_area(b)[None]).sub_(inter)
    return inter.div_(union)


def nms(boxes: torch.Tensor, scores: torch.Tensor, iou_threshold: float) -> torch.Tensor:
    """Indices of the boxes greedy NMS keeps, by decreasing score (int64)."""
    if boxes.numel() == 0:
        return torch.empty((0,), dtype=torch.int64, device=boxes.device)
    order = torch.sort(scores, descending=True, stable=True).indices
    ordered = boxes[order].float()
    # suppresses[i, j]: the earlier box i removes the later box j if i survives
    suppresses = torch.triu(pairwise_iou(ordered, ordered) > iou_threshold, diagonal=1).to(torch.float32)
    keep = torch.ones(len(order), dtype=torch.bool, device=boxes.device)
    while True:
        survivors = (keep.to(torch.float32) @ suppresses) == 0
        if torch.equal(survivors, keep):
            return order[keep]
        keep = survivors


def batched_nms(boxes: torch.Tensor, scores: torch.Tensor, groups: torch.Tensor,
                iou_threshold: float) -> torch.Tensor:
    """NMS within each group (class or pyramid level), as torchvision's batched_nms on CUDA; indices
    by decreasing score."""
    boxes = boxes.float()
    if boxes.numel() == 0:
        return torch.empty((0,), dtype=torch.int64, device=boxes.device)
    if boxes.numel() <= COORDINATE_TRICK_MAX_NUMEL:
        # shifting each group by more than the largest coordinate keeps groups from overlapping
        offsets = groups.to(boxes) * (boxes.max() + 1)
        return nms(boxes + offsets[:, None], scores, iou_threshold)
    kept = torch.zeros(len(boxes), dtype=torch.bool, device=boxes.device)
    for group in torch.unique(groups):  # one pass per class, as torchvision does for many boxes
        members = torch.nonzero(groups == group).flatten()
        kept[members[nms(boxes[members], scores[members], iou_threshold)]] = True
    kept = torch.nonzero(kept).flatten()
    return kept[torch.sort(scores[kept], descending=True, stable=True).indices]


def roi_align(features: torch.Tensor, rois: torch.Tensor, output_size: tuple[int, int], spatial_scale: float,
              sampling_ratio: int = 0, aligned: bool = True) -> torch.Tensor:
    """torchvision.ops.roi_align: features (N, C, H, W), rois (R, 5) = (image index, x1, y1, x2, y2)
    in input pixels -> (R, C, out_h, out_w). Computed in float32 (as torchvision's autocast does)
    and returned in the features' dtype."""
    out_h, out_w = output_size
    n, channels, height, width = features.shape
    device = features.device
    if len(rois) == 0:
        return features.new_zeros((0, channels, out_h, out_w))
    rois = rois.float()
    offset = 0.5 if aligned else 0.0
    x1 = rois[:, 1] * spatial_scale - offset
    y1 = rois[:, 2] * spatial_scale - offset
    roi_w = rois[:, 3] * spatial_scale - offset - x1
    roi_h = rois[:, 4] * spatial_scale - offset - y1
    if not aligned:  # the legacy op forces ROIs to at least one feature cell
        roi_w, roi_h = roi_w.clamp(min=1.0), roi_h.clamp(min=1.0)
    bin_w, bin_h = roi_w / out_w, roi_h / out_h
    if sampling_ratio > 0:
        grid_w = torch.full_like(roi_w, sampling_ratio, dtype=torch.int64)
        grid_h = torch.full_like(roi_h, sampling_ratio, dtype=torch.int64)
    else:
        grid_w = torch.ceil(roi_w / out_w).clamp(min=0).to(torch.int64)
        grid_h = torch.ceil(roi_h / out_h).clamp(min=0).to(torch.int64)
    count = (grid_w * grid_h).clamp(min=1).to(torch.float32)

    bins = out_h * out_w
    samples_per_roi = bins * grid_h * grid_w
    roi_of_sample = torch.repeat_interleave(torch.arange(len(rois), device=device), samples_per_roi)
    first_sample = torch.cumsum(samples_per_roi, 0) - samples_per_roi
    flat = features.permute(0, 2, 3, 1).reshape(n * height * width, channels).float()
    output = torch.zeros((len(rois) * bins, channels), dtype=torch.float32, device=device)

    for start in range(0, len(roi_of_sample), ROI_ALIGN_CHUNK):
        r = roi_of_sample[start:start + ROI_ALIGN_CHUNK]
        local = torch.arange(start, start + len(r), device=device) - first_sample[r]
        gw, gh = grid_w[r], grid_h[r]
        # local = ((bin_y * out_w + bin_x) * gh + iy) * gw + ix
        ix = local % gw
        iy = (local // gw) % gh
        bin_index = local // (gw * gh)
        bin_y, bin_x = bin_index // out_w, bin_index % out_w
        y = y1[r] + bin_y * bin_h[r] + (iy + 0.5) * bin_h[r] / gh
        x = x1[r] + bin_x * bin_w[r] + (ix + 0.5) * bin_w[r] / gw
        inside = (y >= -1.0) & (y <= height) & (x >= -1.0) & (x <= width)
        y, x = y.clamp(min=0.0), x.clamp(min=0.0)
        y_low, x_low = y.to(torch.int64), x.to(torch.int64)
        y_last, x_last = y_low >= height - 1, x_low >= width - 1
        y_low = torch.where(y_last, height - 1, y_low)
        x_low = torch.where(x_last, width - 1, x_low)
        y = torch.where(y_last, y_low.to(y.dtype), y)
        x = torch.where(x_last, x_low.to(x.dtype), x)
        y_high = torch.where(y_last, y_low, y_low + 1)
        x_high = torch.where(x_last, x_low, x_low + 1)
        ly, lx = y - y_low, x - x_low
        hy, hx = 1.0 - ly, 1.0 - lx
        scale = inside.to(torch.float32) / count[r]
        base = rois[r, 0].to(torch.int64) * (height * width)
        value = (hy * hx * scale)[:, None] * flat[base + y_low * width + x_low]
        value += (hy * lx * scale)[:, None] * flat[base + y_low * width + x_high]
        value += (ly * hx * scale)[:, None] * flat[base + y_high * width + x_low]
        value += (ly * lx * scale)[:, None] * flat[base + y_high * width + x_high]
        output.index_add_(0, r * bins + bin_index, value)

    return output.view(len(rois), out_h, out_w, channels).permute(0, 3, 1, 2).to(features.dtype)
