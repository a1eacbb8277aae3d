"""ViTDet (TRAM's detector): the released key layout, the pickle reader, and each box operation
against plain loops or closed-form maths on tiny configurations."""

from __future__ import annotations

import math
import os
import pickle

import numpy as np
import pytest
import torch
from helpers.checkpoints import state_dict_from_manifest, write_checkpoint

from tram_engine.models.checkpoint import (CheckpointError, build_on_meta, check_checkpoint, check_state_dict,
                                           load_into)
from tram_engine.people.paper import roi
from tram_engine.people.paper.vitdet import (PAPER, ViTDetConfig, ViTDetDetector, apply_deltas, arrange_boxes,
                                             box_levels, build_vitdet, cell_anchors, grid_anchors, load_vitdet,
                                             read_detectron2_pickle, resize_rgb, resized_shape, vitdet_spec)

MANIFEST = "vitdet_h_cascade"


# --- references written as loops, straight from the kernels' definitions ---

def roi_align_loop(feat, rois, out_hw, scale, sampling_ratio, aligned):
    n, c, height, width = feat.shape
    out = torch.zeros(len(rois), c, *out_hw, dtype=torch.float64)
    f = feat.double()

    def bilinear(b, y, x):
        if y < -1.0 or y > height or x < -1.0 or x > width:
            return torch.zeros(c, dtype=torch.float64)
        y, x = max(y, 0.0), max(x, 0.0)
        y0, x0 = int(y), int(x)
        if y0 >= height - 1:
            y0 = y1 = height - 1
            y = float(y0)
        else:
            y1 = y0 + 1
        if x0 >= width - 1:
            x0 = x1 = width - 1
            x = float(x0)
        else:
            x1 = x0 + 1
        ly, lx = y - y0, x - x0
        return ((1 - ly) * (1 - lx) * f[b, :, y0, x0] + (1 - ly) * lx * f[b, :, y0, x1]
                + ly * (1 - lx) * f[b, :, y1, x0] + ly * lx * f[b, :, y1, x1])

    off = 0.5 if aligned else 0.0
    for r, (b, x1, y1, x2, y2) in enumerate(rois.tolist()):
        sx, sy = x1 * scale - off, y1 * scale - off
        rw, rh = x2 * scale - off - sx, y2 * scale - off - sy
        if not aligned:
            rw, rh = max(rw, 1.0), max(rh, 1.0)
        bw, bh = rw / out_hw[1], rh / out_hw[0]
        gh = sampling_ratio if sampling_ratio > 0 else max(math.ceil(rh / out_hw[0]), 0)
        gw = sampling_ratio if sampling_ratio > 0 else max(math.ceil(rw / out_hw[1]), 0)
        count = max(gh * gw, 1)
        for ph in range(out_hw[0]):
            for pw in range(out_hw[1]):
                acc = torch.zeros(c, dtype=torch.float64)
                for iy in range(gh):
                    for ix in range(gw):
                        y = sy + ph * bh + (iy + 0.5) * bh / gh
                        x = sx + pw * bw + (ix + 0.5) * bw / gw
                        acc += bilinear(int(b), y, x)
                out[r, :, ph, pw] = acc / count
    return out


def iou_pair(a, b):
    iw = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    ih = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = iw * ih
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


def greedy_nms_loop(boxes, scores, threshold):
    order = sorted(range(len(boxes)), key=lambda i: -scores[i])
    kept = []
    for i in order:
        if all(iou_pair(boxes[i], boxes[k]) <= threshold for k in kept):
            kept.append(i)
    return kept


def random_boxes(gen, n, clusters=6, spread=6.0, size=200.0):
    centres = torch.rand(clusters, 2, generator=gen) * size
    wh = torch.rand(clusters, 2, generator=gen) * 60 + 10
    pick = torch.randint(0, clusters, (n,), generator=gen)
    ctr = centres[pick] + torch.randn(n, 2, generator=gen) * spread
    half = (wh[pick] + torch.randn(n, 2, generator=gen) * spread).clamp(min=2) / 2
    return torch.cat([ctr - half, ctr + half], 1)


# --- ROIAlign, NMS ---

@pytest.mark.parametrize("aligned,sampling_ratio", [(True, 0), (False, 0), (True, 2)])
def test_roi_align_matches_the_kernel_loop(one_torch_thread, monkeypatch, aligned, sampling_ratio):
    gen = torch.Generator().manual_seed(3)
    feat = torch.randn(2, 3, 9, 11, generator=gen)
    rois = torch.tensor([[0, 4.0, 4.0, 30.0, 26.0],      # inside
                         [1, -10.0, -6.0, 12.0, 50.0],   # past the top-left and the bottom
                         [0, 30.0, 20.0, 60.0, 44.0],    # past the bottom-right corner
                         [1, 10.0, 10.0, 10.0, 10.0],    # empty
                         [0, 2.0, 3.0, 3.0, 40.0],       # thin and tall: grids differ per axis
                         [1, 0.0, 0.0, 44.0, 36.0]])     # the whole map
    monkeypatch.setattr(roi, "ROI_ALIGN_CHUNK", 37)     # chunk edges fall inside ROIs and bins
    got = roi.roi_align(feat, rois, (3, 4), 0.25, sampling_ratio, aligned)
    want = roi_align_loop(feat, rois, (3, 4), 0.25, sampling_ratio, aligned)
    assert got.shape == (6, 3, 3, 4)
    assert torch.allclose(got.double(), want, atol=1e-5)


def test_roi_align_of_a_linear_map_is_the_bin_centre_value(one_torch_thread):
    # Bilinear sampling is exact on a linear map, and the samples of a bin are symmetric about its
    # centre, so with aligned=True each bin's value is the map at the bin centre (in pixels - 0.5).
    ys, xs = torch.meshgrid(torch.arange(30.0), torch.arange(40.0), indexing="ij")
    feat = (2.0 * xs - 3.0 * ys + 1.0)[None, None]
    box = torch.tensor([[0, 12.0, 8.0, 52.0, 40.0]])    # stride 2: cells 6..26 x 4..20
    got = roi.roi_align(feat, box, (4, 5), 0.5, 0, True)[0, 0]
    cx = 12.0 * 0.5 - 0.5 + (torch.arange(5) + 0.5) * (20.0 / 5)
    cy = 8.0 * 0.5 - 0.5 + (torch.arange(4) + 0.5) * (16.0 / 4)
    assert torch.allclose(got, 2.0 * cx[None] - 3.0 * cy[:, None] + 1.0, atol=1e-4)


@pytest.mark.parametrize("threshold", [0.3, 0.5, 0.7])
def test_nms_is_greedy_nms(one_torch_thread, threshold):
    gen = torch.Generator().manual_seed(int(threshold * 10))
    boxes = random_boxes(gen, 300)
    scores = torch.rand(300, generator=gen)
    got = roi.nms(boxes, scores, threshold).tolist()
    assert got == greedy_nms_loop(boxes.tolist(), scores.tolist(), threshold)
    assert roi.nms(boxes[:0], scores[:0], threshold).shape == (0,)


@pytest.mark.parametrize("per_group", [False, True])
def test_batched_nms_is_nms_per_group(one_torch_thread, monkeypatch, per_group):
    if per_group:  # the many-boxes path: NMS group by group
        monkeypatch.setattr(roi, "COORDINATE_TRICK_MAX_NUMEL", 0)
    gen = torch.Generator().manual_seed(11)
    boxes = random_boxes(gen, 240, clusters=4)
    scores = torch.rand(240, generator=gen)
    groups = torch.randint(0, 3, (240,), generator=gen)
    want = []
    for g in range(3):
        members = torch.nonzero(groups == g).flatten().tolist()
        kept = greedy_nms_loop([boxes[i].tolist() for i in members], [scores[i].item() for i in members], 0.5)
        want += [members[k] for k in kept]
    want.sort(key=lambda i: -scores[i].item())
    assert roi.batched_nms(boxes, scores, groups, 0.5).tolist() == want


# --- boxes, anchors, levels ---

def test_box_decoding_inverts_the_rcnn_encoding(one_torch_thread):
    gen = torch.Generator().manual_seed(5)
    src = random_boxes(gen, 50)
    dst = random_boxes(gen, 50)
    for weights in PAPER.cascade_weights + ((1.0, 1.0, 1.0, 1.0),):
        wx, wy, ww, wh = weights
        sw, sh = src[:, 2] - src[:, 0], src[:, 3] - src[:, 1]
        tw, th = dst[:, 2] - dst[:, 0], dst[:, 3] - dst[:, 1]
        deltas = torch.stack([wx * ((dst[:, 0] + tw / 2) - (src[:, 0] + sw / 2)) / sw,
                              wy * ((dst[:, 1] + th / 2) - (src[:, 1] + sh / 2)) / sh,
                              ww * torch.log(tw / sw), wh * torch.log(th / sh)], 1)
        assert torch.allclose(apply_deltas(deltas, src, weights), dst, atol=1e-3)
    # the cascade's three stages, coarse to fine, as the config's Box2BoxTransform weights
    assert PAPER.cascade_weights == ((10, 10, 5, 5), (20, 20, 10, 10), (30, 30, 15, 15))
    box = torch.tensor([[10.0, 20.0, 30.0, 60.0]])
    moved = apply_deltas(torch.tensor([[20.0, 0.0, 10.0 * math.log(2.0), 0.0]]), box, (20, 20, 10, 10))
    assert torch.allclose(moved, torch.tensor([[20.0, 20.0, 60.0, 60.0]]))   # one width right, twice as wide
    huge = apply_deltas(torch.tensor([[0.0, 0.0, 1e4, 1e4]]), box, (1, 1, 1, 1))
    assert torch.allclose(huge[0, 2] - huge[0, 0], torch.tensor(20.0 * 1000 / 16))   # dw clamped to log(1000/16)


def test_anchors_follow_the_rpn_layout():
    cells = cell_anchors(64, PAPER.aspect_ratios)
    w, h = cells[:, 2] - cells[:, 0], cells[:, 3] - cells[:, 1]
    assert torch.allclose(w * h, torch.full((3,), 64.0 ** 2))
    assert torch.allclose(h / w, torch.tensor([0.5, 1.0, 2.0]))
    assert torch.allclose(cells[:, :2] + cells[:, 2:], torch.zeros(3, 2))   # centred on 0
    anchors = grid_anchors(cells, (2, 3), stride=8, offset=0.0)
    assert anchors.shape == (2 * 3 * 3, 4)
    centres = (anchors[:, :2] + anchors[:, 2:]) / 2
    # location-major (rows, then columns), the three aspect ratios within each location, offset 0
    want = torch.tensor([[x * 8.0, y * 8.0] for y in range(2) for x in range(3) for _ in range(3)])
    assert torch.allclose(centres, want, atol=1e-5)
    assert torch.allclose(anchors[3:6] - anchors[0:3], torch.tensor([[8.0, 0, 8, 0]] * 3))
    assert PAPER.anchor_sizes == (32, 64, 128, 256, 512) and PAPER.strides == (4, 8, 16, 32, 64)


def test_boxes_pool_from_the_level_their_size_picks():
    def box(side):
        return [0.0, 0.0, side, side]
    boxes = torch.tensor([box(224), box(223.9), box(112), box(111.9), box(448), box(5000), box(8), [0, 0, 448, 112]])
    # floor(4 + log2(sqrt(area) / 224)) clamped to p2..p5, as an index from p2
    assert box_levels(boxes, PAPER).tolist() == [2, 1, 1, 0, 3, 3, 0, 2]


def test_simple_feature_pyramid_shapes(one_torch_thread):
    torch.manual_seed(0)
    cfg = ViTDetConfig.tiny()
    model = build_vitdet(cfg).eval()
    with torch.no_grad():
        levels = model.backbone(torch.randn(1, 3, 128, 128))
    assert [tuple(x.shape) for x in levels] == [(1, 16, 128 // s, 128 // s) for s in cfg.strides]
    assert [n for n, _ in model.backbone.named_children() if n.startswith("simfp")] == \
        ["simfp_2", "simfp_3", "simfp_4", "simfp_5"]
    paper = build_on_meta(lambda: build_vitdet(PAPER))
    with torch.device("meta"):
        levels = paper.backbone(torch.empty(1, 3, 1024, 1024))
    assert [tuple(x.shape[1:]) for x in levels] == [(256, 256, 256), (256, 128, 128), (256, 64, 64),
                                                    (256, 32, 32), (256, 16, 16)]
    blocks = paper.backbone.net.blocks
    assert [i for i, b in enumerate(blocks) if b.window_size == 0] == [7, 15, 23, 31]
    assert {b.window_size for b in blocks} == {0, 14}


# --- input size and resize ---

@pytest.mark.parametrize("hw,want", [((720, 1280), (576, 1024)), ((1080, 1920), (576, 1024)),
                                     ((480, 640), (768, 1024)), ((1920, 1080), (1024, 576)),
                                     ((1000, 1000), (1024, 1024)), ((333, 500), (682, 1024))])
def test_resize_shortest_edge_1024_max_1024(hw, want):
    assert resized_shape(*hw, 1024, 1024) == want


def test_resize_matches_pil_bilinear():
    Image = pytest.importorskip("PIL.Image")
    rgb = np.random.default_rng(2).integers(0, 256, (61, 97, 3), dtype=np.uint8)
    rgb = np.ascontiguousarray(np.cumsum(rgb, axis=1) % 256).astype(np.uint8)   # some structure, some edges
    for size in [(40, 64), (122, 194), (61, 50)]:
        pil = np.asarray(Image.fromarray(rgb).resize((size[1], size[0]), Image.BILINEAR))
        ours = resize_rgb(rgb, size).permute(1, 2, 0).numpy()
        assert np.abs(ours.astype(int) - pil.astype(int)).max() <= 1


# --- checkpoint layout and files ---

def test_released_layout_loads_exactly():
    state = state_dict_from_manifest(MANIFEST)
    assert len(state) == 561
    report = check_state_dict(vitdet_spec(), {"model": state, "__author__": "Detectron2 Model Zoo"})
    assert report.ok, report.format()
    assert report.matched == 561 and not report.ignored
    assert sum(t.numel() for t in state.values()) == 691_468_958


def test_bad_keys_are_named():
    state = state_dict_from_manifest(MANIFEST)
    del state["roi_heads.box_predictor.2.cls_score.bias"]
    state["backbone.net.blocks.7.attn.rel_pos_h"] = torch.zeros(27, 80)   # a windowed table in a global block
    state["roi_heads.box_predictor.0.bbox_pred.weight"] = torch.zeros(320, 1024)   # class-specific deltas
    state["roi_heads.keypoint_head.fcn1.weight"] = torch.zeros(1)
    module = build_on_meta(vitdet_spec().build)
    with pytest.raises(CheckpointError) as err:
        load_into(module, vitdet_spec(), {"model": state}, source="model_final_f05665.pkl", assign=True)
    text = str(err.value)
    for name in ["model_final_f05665.pkl", "roi_heads.box_predictor.2.cls_score.bias",
                 "backbone.net.blocks.7.attn.rel_pos_h", "roi_heads.box_predictor.0.bbox_pred.weight",
                 "roi_heads.keypoint_head.fcn1.weight"]:
        assert name in text


@pytest.mark.parametrize("entry,prefix", [("model", ""), (None, ""), (None, "module.")])
def test_torch_state_dict_files_check(tmp_path, entry, prefix):
    state = {prefix + k: v for k, v in state_dict_from_manifest(MANIFEST).items()}
    path = write_checkpoint(tmp_path / "vitdet.pth", state, entry)
    report = check_checkpoint(path, "vitdet")
    assert report.ok and report.matched == 561, report.format()


def tiny_zoo_pickle(path, model, protocol):
    arrays = {k: v.detach().numpy().copy() for k, v in model.state_dict().items()}
    with open(path, "wb") as fh:
        pickle.dump({"model": arrays, "__author__": "Detectron2 Model Zoo"}, fh, protocol=protocol)
    return path


@pytest.mark.parametrize("protocol", [2, 4])
def test_zoo_pickle_loads_into_the_model(one_torch_thread, tmp_path, protocol):
    torch.manual_seed(1)
    cfg = ViTDetConfig.tiny()
    source = build_vitdet(cfg)
    path = tiny_zoo_pickle(tmp_path / "model_final_tiny.pkl", source, protocol)
    obj = read_detectron2_pickle(path)
    assert obj["__author__"] == "Detectron2 Model Zoo" and isinstance(obj["model"]["backbone.net.pos_embed"],
                                                                        np.ndarray)
    loaded = load_vitdet(path, config=cfg)
    for name, tensor in source.state_dict().items():
        assert torch.equal(loaded.state_dict()[name], tensor), name
    assert check_checkpoint(path, "vitdet").missing   # the paper layout wants the full-size keys


class _RunsCode:
    def __reduce__(self):
        return (os.system, ("echo pwned",))


def test_pickle_with_code_is_refused(tmp_path):
    path = tmp_path / "model_final_f05665.pkl"
    with open(path, "wb") as fh:
        pickle.dump({"model": {"x": _RunsCode()}, "__author__": "x"}, fh, protocol=2)
    with pytest.raises(CheckpointError) as err:
        read_detectron2_pickle(path)
    assert str(path) in str(err.value) and "system" in str(err.value) and "refused global" in str(err.value)
    with open(path, "wb") as fh:
        pickle.dump({"blobs": {"conv1_w": np.zeros(3, np.float32)}}, fh)
    with pytest.raises(CheckpointError, match="__author__"):
        read_detectron2_pickle(path)
    path.write_bytes(b"not a pickle")
    with pytest.raises(CheckpointError, match=str(path)):
        read_detectron2_pickle(path)


# --- detection end to end ---

def set_class_logits(model, stage_biases):
    """Every stage predicts the given class logits for every box, with zero deltas (boxes = proposals)."""
    with torch.no_grad():
        for predictor, bias in zip(model.roi_heads.box_predictor, stage_biases):
            predictor.cls_score.weight.zero_()
            predictor.cls_score.bias.copy_(torch.tensor(bias))
            predictor.bbox_pred.weight.zero_()
            predictor.bbox_pred.bias.zero_()


def test_detect_keeps_large_people_sorted_by_area(one_torch_thread):
    torch.manual_seed(2)
    cfg = ViTDetConfig.tiny()
    model = build_vitdet(cfg)
    set_class_logits(model, [[3.0, 0.0, 0.0, 0.0]] * 3)
    detector = ViTDetDetector(model)
    rgb = np.random.default_rng(4).integers(0, 256, (96, 160, 3), dtype=np.uint8)
    boxes, scores, classes = detector.raw_detections(rgb)
    assert len(boxes) > 5 and (classes == 0).all()
    assert (boxes[:, 0] >= 0).all() and (boxes[:, 2] <= 160).all() and (boxes[:, 3] <= 96).all()
    assert len(boxes) <= cfg.detections_per_image

    found = detector.detect(rgb, min_size=40)
    assert found.shape[1] == 5 and found.dtype == np.float32
    w, h = found[:, 2] - found[:, 0], found[:, 3] - found[:, 1]
    assert (np.maximum(w, h) > 40).all() and (found[:, 4] > 0.25).all()
    assert (np.diff(w * h) <= 0).all()
    everything = detector.detect(rgb, min_size=None)
    assert len(everything) == len(boxes) > len(found)
    assert np.allclose(np.sort(everything[:, 4]), np.sort(scores.numpy()))


def test_cascade_scores_are_the_mean_of_the_three_stages(one_torch_thread):
    torch.manual_seed(3)
    model = build_vitdet(ViTDetConfig.tiny())
    biases = [[2.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [1.0, 0.0, 0.0, -1.0]]
    set_class_logits(model, biases)
    rgb = np.random.default_rng(5).integers(0, 256, (128, 128, 3), dtype=np.uint8)
    found = ViTDetDetector(model).detect(rgb, min_size=None)
    person = np.mean([np.exp(b[0]) / np.exp(b).sum() for b in biases])
    assert len(found) and np.allclose(found[:, 4], person, atol=1e-6)

    # the same mean decides the threshold: a person below 0.25 on average is not returned
    set_class_logits(model, [[0.0, 3.0, 3.0, 0.0]] * 3)
    detector = ViTDetDetector(model)
    assert detector.detect(rgb, min_size=None).shape == (0, 5)
    assert len(detector.raw_detections(rgb)[0]) > 0   # the other classes are still found


def test_arrange_boxes_as_tram():
    boxes = np.array([[0, 0, 50, 50, 0.9], [0, 0, 120, 10, 0.8], [0, 0, 200, 200, 0.7], [0, 0, 101, 90, 0.6],
                      [0, 0, 100, 100, 0.95]], np.float32)
    out = arrange_boxes(boxes, 100)
    assert out[:, 4].tolist() == pytest.approx([0.7, 0.6, 0.8])   # areas 40000, 9090, 1200; w or h > 100


def test_detect_checks_its_input_and_precision(one_torch_thread):
    model = build_vitdet(ViTDetConfig.tiny())
    with pytest.raises(ValueError, match="precision"):
        ViTDetDetector(model, precision="int8")
    with pytest.raises(ValueError, match="uint8"):
        ViTDetDetector(model).detect(np.zeros((64, 64, 3), np.float32))
    found = ViTDetDetector(model, precision="bf16").detect(np.zeros((64, 64, 3), np.uint8), min_size=None)
    assert found.shape[1] == 5
