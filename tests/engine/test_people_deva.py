"""DEVA (TRAM's tracker): the released key layout, each block against independent maths, the memory
read-out against a naive loop, the semi-online tracker on a synthetic clip, and TRAM's association.

The full-size network is only built on the meta device or from manifest-shaped files of small
storage (tests/helpers/checkpoints.py); everything that runs uses DevaConfig.tiny().
"""

import math
import warnings

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from helpers.checkpoints import manifest, state_dict_from_manifest, write_checkpoint
from helpers.deva import identity_alignment, tiny_tracker
from tram_engine.models.checkpoint import CheckpointError, build_on_meta, check_checkpoint, module_shapes
from tram_engine.people.paper.deva import DevaConfig, DevaNetwork, aggregate, gated_update, load_deva

TINY = DevaConfig.tiny()


@pytest.fixture
def tiny_net(one_torch_thread):
    torch.manual_seed(0)
    net = DevaNetwork(TINY).eval()
    for module in net.modules():           # non-trivial BatchNorm statistics, as a trained file has
        if isinstance(module, torch.nn.BatchNorm2d):
            module.running_mean.uniform_(-0.2, 0.2)
            module.running_var.uniform_(0.5, 1.5)
    return net


# --- the released layout -------------------------------------------------------------------------------------

def test_module_matches_every_official_name_shape_and_count():
    official = manifest("deva_propagation")
    ours = build_on_meta(DevaNetwork)
    assert list(module_shapes(ours).items()) == [(k["name"], tuple(k["shape"])) for k in official["keys"]]
    assert sum(p.numel() for p in ours.parameters()) == official["summary"]["total_parameters"] == 69_155_657
    assert {n for n, _ in ours.named_buffers()} == {k["name"] for k in official["keys"] if k["kind"] == "buffer"}


def test_released_layout_loads_strictly_with_its_batchnorm_buffers(tmp_path):
    state = state_dict_from_manifest("deva_propagation")
    path = write_checkpoint(tmp_path / "DEVA-propagation.pth", state, None)
    report = check_checkpoint(path, "deva")
    assert report.ok and report.matched == 420 and not report.ignored
    net = load_deva(path)
    loaded = net.state_dict()
    for name in ("pixel_encoder.layer3.5.bn3.running_var", "mask_encoder.bn1.running_mean",
                 "mask_decoder.sensory_linear_pred.projection.weight"):
        assert torch.equal(loaded[name], state[name])
    assert not net.training


def test_misshaped_missing_and_prefixed_keys_are_named(tmp_path):
    state = state_dict_from_manifest("deva_propagation")
    del state["mask_decoder.pred.bias"]
    state["key_proj.e_proj.weight"] = torch.zeros(64, 256, 3, 3)
    path = write_checkpoint(tmp_path / "bad.pth", state, None)
    report = check_checkpoint(path, "deva")
    assert report.missing == ["mask_decoder.pred.bias"]
    assert report.mismatched == [("key_proj.e_proj.weight", (64, 256, 3, 3), (64, 512, 3, 3))]
    with pytest.raises(CheckpointError, match=r"bad\.pth(.*\n)*.*mask_decoder\.pred\.bias"):
        load_deva(path)
    # the official loader strips nothing: a DDP-style file does not load
    prefixed = {f"module.{k}": v for k, v in state_dict_from_manifest("deva_propagation").items()}
    report = check_checkpoint(write_checkpoint(tmp_path / "ddp.pth", prefixed, None), "deva")
    assert len(report.missing) == 420 and len(report.unexpected) == 420


# --- blocks against independent maths ------------------------------------------------------------------------

def test_gated_update_is_the_written_out_gru_variant(one_torch_thread):
    torch.manual_seed(1)
    c = 3
    values, h = torch.randn(1, 2, 3 * c, 2, 2), torch.randn(1, 2, c, 2, 2)
    f, u, n = values[:, :, :c], values[:, :, c:2 * c], values[:, :, 2 * c:]
    sig = lambda x: 1 / (1 + torch.exp(-x))
    expected = sig(f) * h * (1 - sig(u)) + sig(u) * torch.tanh(n)
    assert torch.allclose(gated_update(values, h), expected, atol=1e-6)


def test_cbam_against_pooled_mlp_and_spatial_conv_by_hand(tiny_net):
    cbam = tiny_net.mask_decoder.fuser.attention
    x = torch.randn(2, TINY.value_dim, 5, 7)
    lin1, lin2 = cbam.ChannelGate.mlp[1], cbam.ChannelGate.mlp[3]
    mlp = lambda v: lin2(torch.relu(lin1(v)))
    channel = torch.sigmoid(mlp(x.mean((2, 3))) + mlp(x.amax((2, 3))))
    y = x * channel[:, :, None, None]
    conv = cbam.SpatialGate.spatial["conv"]
    pooled = torch.stack([y.max(1).values, y.mean(1)], 1)
    spatial = torch.sigmoid(F.conv2d(pooled, conv.weight, conv.bias, padding=3))
    assert torch.allclose(cbam(x), y * spatial, atol=1e-6)


def test_aggregate_background_is_product_of_complements():
    p = torch.tensor([[0.9, 0.2], [0.0, 0.5]]).view(2, 2, 1)          # 2 objects, 2 pixels
    logits = aggregate(p, dim=0)
    bg = (1 - p[0]) * (1 - p[1])
    full = torch.cat([bg[None], p]).clamp(1e-7, 1 - 1e-7)
    assert torch.allclose(logits, torch.log(full / (1 - full)), atol=1e-5)
    one_hot = torch.tensor([[1.0, 0.0], [0.0, 0.0]]).view(2, 2, 1)
    prob = torch.softmax(aggregate(one_hot, dim=0), dim=0)
    assert prob[1, 0, 0] > 0.999 and prob[0, 1, 0] > 0.999


def test_key_projection_terms(tiny_net):
    x = torch.randn(1, TINY.pix_feat_dim, 3, 4)
    key, shrinkage, selection = tiny_net.key_proj(x)
    kp = tiny_net.key_proj
    assert torch.allclose(shrinkage, F.conv2d(x, kp.d_proj.weight, kp.d_proj.bias, padding=1) ** 2 + 1)
    assert torch.allclose(selection, torch.sigmoid(F.conv2d(x, kp.e_proj.weight, kp.e_proj.bias, padding=1)))
    assert key.shape == (1, TINY.key_dim, 3, 4) and shrinkage.min() >= 1


def test_image_features_have_the_official_strides(tiny_net):
    with torch.inference_mode():
        out = tiny_net.encode_image(torch.randn(1, 3, 64, 96))
    f16, f8, f4 = out["features"]
    assert f16.shape == (1, TINY.pix_feat_dim, 4, 6)
    assert f8.shape == (1, TINY.image_dims[1], 8, 12) and f4.shape == (1, TINY.image_dims[0], 16, 24)
    assert out["key"].shape == (1, TINY.key_dim, 4, 6) and out["shrinkage"].shape == (1, 1, 4, 6)


def test_objects_are_processed_independently_and_chunking_changes_nothing(tiny_net):
    """Every layer after the image encoder works per object: three objects at once, in chunks of
    two, and one by one give the same values, sensory memory and logits."""
    torch.manual_seed(2)
    image = torch.randn(1, 3, 64, 96)
    masks = (torch.rand(1, 3, 64, 96) > 0.6).float()
    sensory = torch.randn(1, 3, TINY.value_dim, 4, 6) * 0.1
    with torch.inference_mode():
        feats = tiny_net.encode_image(image)["features"]
        value, new_sensory = tiny_net.encode_mask(image, feats, sensory, masks, chunk_size=2)
        readout = torch.randn_like(value)
        seg_sensory, _ = tiny_net.segment(feats, readout, new_sensory, masks, chunk_size=2)
        for k in range(3):
            v1, s1 = tiny_net.encode_mask(image, feats, sensory[:, k:k + 1], masks[:, k:k + 1])
            assert torch.allclose(v1, value[:, k:k + 1], atol=1e-5)
            assert torch.allclose(s1, new_sensory[:, k:k + 1], atol=1e-5)
            s2, _ = tiny_net.segment(feats, readout[:, k:k + 1], new_sensory[:, k:k + 1], masks[:, k:k + 1])
            assert torch.allclose(s2, seg_sensory[:, k:k + 1], atol=1e-5)
        _, logits_all = tiny_net.mask_decoder(feats, readout, new_sensory,
                                              F.interpolate(masks, size=(4, 6), mode="area").unsqueeze(2))
        _, logits_one = tiny_net.mask_decoder(feats, readout[:, 1:2], new_sensory[:, 1:2],
                                              F.interpolate(masks[:, 1:2], size=(4, 6), mode="area").unsqueeze(2))
    assert logits_all.shape == (1, 3, 16, 24)
    assert torch.allclose(logits_all[:, 1:2], logits_one, atol=1e-5)


def test_segment_is_softmax_of_upsampled_aggregate(tiny_net):
    torch.manual_seed(3)
    image = torch.randn(1, 3, 32, 48)
    masks = (torch.rand(1, 2, 32, 48) > 0.5).float()
    with torch.inference_mode():
        feats = tiny_net.encode_image(image)["features"]
        value, sensory = tiny_net.encode_mask(image, feats, torch.zeros(1, 2, TINY.value_dim, 2, 3), masks)
        _, prob = tiny_net.segment(feats, value, sensory, masks, update_sensory=False)
        small = F.interpolate(masks, size=(2, 3), mode="area").unsqueeze(2)
        _, logits = tiny_net.mask_decoder(feats, value, sensory, small, update_sensory=False)
    p = torch.sigmoid(logits[0])
    bg = torch.prod(1 - p, 0, keepdim=True)
    full = torch.cat([bg, p]).clamp(1e-7, 1 - 1e-7)
    expected = torch.softmax(F.interpolate(torch.log(full / (1 - full))[None], scale_factor=4, mode="bilinear"), 1)
    assert prob.shape == (1, 3, 32, 48)
    assert torch.allclose(prob, expected, atol=1e-5)
    assert math.isclose(float(prob.sum(1).mean()), 1.0, rel_tol=1e-5)


# --- memory read-out against a naive computation -------------------------------------------------------------

def naive_readout(mem_key, mem_shrinkage, mem_values, query_key, query_selection, top_k):
    """Loop over query pixels: the anisotropic L2 similarity of every memory element, its top k,
    softmax, weighted values; also each element's summed weight (usage)."""
    ck, n = mem_key.shape
    out = np.zeros((mem_values.shape[0], query_key.shape[1]))
    usage = np.zeros(n)
    for m in range(query_key.shape[1]):
        sims = [-mem_shrinkage[0, i] * sum(query_selection[c, m] * (mem_key[c, i] - query_key[c, m]) ** 2
                                            for c in range(ck)) / math.sqrt(ck) for i in range(n)]
        best = sorted(range(n), key=lambda i: -sims[i])[:top_k]
        weights = np.exp([sims[i] for i in best])
        weights /= weights.sum()
        for w, i in zip(weights, best):
            out[:, m] += w * mem_values[:, i]
            usage[i] += w
    return out, usage


def test_readout_matches_the_naive_loop():
    from tram_engine.people.paper.deva_memory import readout, similarity, topk_softmax

    rng = np.random.default_rng(5)
    ck, n, m, cv = 4, 12, 5, 3
    mk, qk = rng.normal(size=(ck, n)), rng.normal(size=(ck, m))
    ms, qe = 1 + rng.random((1, n)) * 2, rng.random((ck, m))
    mv = rng.normal(size=(cv, n))
    t = lambda a: torch.tensor(a, dtype=torch.float32)
    affinity, usage = topk_softmax(similarity(t(mk), t(ms), t(qk), t(qe)), top_k=4)
    expected, expected_usage = naive_readout(mk, ms, mv, qk, qe, top_k=4)
    assert torch.allclose(readout(affinity, t(mv)), t(expected), atol=1e-5)
    assert torch.allclose(usage, t(expected_usage), atol=1e-5)
    assert int((affinity > 0).sum(0).max()) == 4                       # exactly k elements per query
    # shrinkage and selection matter: without them the answer differs
    plain, _ = topk_softmax(similarity(t(mk), None, t(qk), None), top_k=4)
    assert not torch.allclose(readout(plain, t(mv)), t(expected), atol=1e-3)


def test_memory_buckets_read_only_the_frames_since_an_object_appeared():
    from tram_engine.people.paper.deva_memory import MemoryManager, MemorySettings

    rng = np.random.default_rng(6)
    ck, cv, h, w = 3, 2, 2, 2
    mem = MemoryManager(MemorySettings(top_k=3, long_term=False), sensory_dim=cv)
    frames = [{"key": rng.normal(size=(ck, h, w)), "shrink": 1 + rng.random((1, h, w)),
               "sel": rng.random((ck, h, w)), "values": rng.normal(size=(2, cv, h, w))} for _ in range(3)]
    t = lambda a: torch.tensor(a, dtype=torch.float32)
    for k, f in enumerate(frames):                   # object 7 from frame 0, object 9 joins at frame 1
        objects = [7] if k == 0 else [7, 9]
        mem.add(t(f["key"]), t(f["shrink"]), t(f["sel"]), t(f["values"][:len(objects)]), objects)
    assert mem.work.buckets == {0: [7], 1: [9]} and mem.work.size(0) == 12 and mem.work.size(1) == 8
    qk, qe = rng.normal(size=(ck, h, w)), rng.random((ck, h, w))
    out = mem.match(t(qk), t(qe))
    for obj, used, slot in ((7, [0, 1, 2], 0), (9, [1, 2], 1)):
        keys = np.concatenate([frames[k]["key"].reshape(ck, -1) for k in used], 1)
        shrink = np.concatenate([frames[k]["shrink"].reshape(1, -1) for k in used], 1)
        values = np.concatenate([frames[k]["values"][0 if k == 0 else slot].reshape(cv, -1) for k in used], 1)
        expected, _ = naive_readout(keys, shrink, values, qk.reshape(ck, -1), qe.reshape(ck, -1), top_k=3)
        assert torch.allclose(out[obj].flatten(1), t(expected), atol=1e-5)
    mem.purge_except([9])
    assert mem.work.buckets == {1: [9]} and list(mem.work.value) == [9] and mem.engaged


def test_long_term_consolidation_keeps_first_and_last_frames_and_makes_prototypes():
    """At max_mid_term_frames the middle frames become num_prototypes prototypes: the most used
    elements' keys, values and shrinkage softmax-mixed over those frames (no top-k)."""
    from tram_engine.people.paper.deva_memory import MemoryManager, MemorySettings

    rng = np.random.default_rng(7)
    ck, cv, hw = 3, 2, 4
    settings = MemorySettings(top_k=3, min_mid_term_frames=2, max_mid_term_frames=4, num_prototypes=3,
                              max_long_term_elements=100)
    mem = MemoryManager(settings, sensory_dim=cv)
    t = lambda a: torch.tensor(a, dtype=torch.float32)
    frames = [(rng.normal(size=(ck, 2, 2)), 1 + rng.random((1, 2, 2)), rng.random((ck, 2, 2)),
               rng.normal(size=(1, cv, 2, 2))) for _ in range(4)]
    for f in frames[:3]:
        mem.add(*(t(a) for a in f[:3]), t(f[3]), [1])
        mem.match(t(rng.normal(size=(ck, 2, 2))), t(rng.random((ck, 2, 2))))   # usage counts
    keys, shrink, sel, values, usage = (x.clone() if torch.is_tensor(x) else {k: v.clone() for k, v in x.items()}
                                        for x in mem.work.sliced(0, 0, 0))
    mem.add(*(t(a) for a in frames[3][:3]), t(frames[3][3]), [1])                 # 4 frames: consolidate
    # candidates: elements [hw, -min*hw + hw) = frames 1 and 2 (frame 3 has no usage yet, frame 0 stays)
    cand = slice(hw, 3 * hw)
    chosen = torch.topk(usage[cand], k=3).indices
    ck_keys, ck_shrink, ck_sel = keys[:, cand], shrink[:, cand], sel[:, cand]
    sims = torch.stack([torch.stack([-ck_shrink[0, i] * (ck_sel[:, j] * (ck_keys[:, i] - ck_keys[:, j]) ** 2).sum()
                                     / math.sqrt(ck) for j in chosen]) for i in range(2 * hw)])
    weights = torch.softmax(sims, dim=0)
    assert torch.allclose(mem.long.key[0], ck_keys[:, chosen])
    assert torch.allclose(mem.long.value[1], values[1][:, cand] @ weights, atol=1e-5)
    assert torch.allclose(mem.long.shrinkage[0], ck_shrink @ weights, atol=1e-5)
    kept = torch.cat([keys[:, :hw], t(frames[3][0]).flatten(1)], 1)               # first frame and the newest
    assert torch.allclose(mem.work.key[0], kept) and mem.work.value[1].shape == (cv, 2 * hw)
    # reading now sees prototypes and working memory together
    assert mem.match(t(rng.normal(size=(ck, 2, 2))), t(rng.random((ck, 2, 2))))[1].shape == (cv, 2, 2)


def test_obsolete_prototypes_go_least_used_first():
    from tram_engine.people.paper.deva_memory import KeyValueStore

    store = KeyValueStore(keep_selection=False)
    store.add(torch.arange(6.0)[None], {3: torch.arange(6.0)[None] * 10}, torch.ones(1, 6), None, bucket=0)
    store.update_usage(0, torch.tensor([5.0, 1.0, 4.0, 0.5, 3.0, 2.0]))
    store.remove_obsolete(0, max_size=4)
    assert store.key[0].tolist() == [[0.0, 2.0, 4.0, 5.0]] and store.value[3].tolist() == [[0.0, 20.0, 40.0, 50.0]]


# --- the semi-online tracker ---------------------------------------------------------------------------------

def square_clip(frames, start_detecting=0, size=(60, 90), side=20, speed=2):
    H, W = size
    for i in range(frames):
        rgb = np.full((H, W, 3), 30, np.uint8)
        x = 10 + speed * i
        rgb[20:20 + side, x:x + side] = (220, 40, 40)
        mask = np.zeros((1, H, W), bool)
        mask[0, 20:20 + side, x:x + side] = True
        scores = np.array([0.9])
        if i < start_detecting:
            mask, scores = mask[:0], scores[:0]
        yield i, rgb, mask, scores


def run(tracker, clip):
    """Every frame's final label maps, in the order they come out (step's, then finish's)."""
    out = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)        # frames before the first detection
        for i, rgb, masks, scores in clip:
            out += tracker.step(i, rgb, masks, scores)
        out += tracker.finish()
    return out


def test_paint_detections_largest_first_so_small_masks_win():
    from tram_engine.people.paper.deva_track import paint_detections

    masks = np.zeros((3, 40, 40), bool)
    masks[0, 10:20, 10:20] = True                 # small, listed first
    masks[1, 0:30, 0:30] = True                   # large, covers the small one
    masks[2, 39, 39] = True                       # one pixel: gone at half size
    label, count = paint_detections(masks, (20, 20))
    assert count == 2
    assert label[7, 7] == 2 and label[2, 2] == 1 and label[19, 19] == 0     # large = 1, small on top = 2
    assert int((label == 2).sum()) == 25


def test_consensus_programme_against_brute_force():
    from itertools import combinations

    from tram_engine.people.paper.deva_track import select_segments

    # a path a-b-c: {b} (2 * 1.5 - 1 = 2.0) beats {a, c} (0.2 + 0.8); d has no partner (weight -1)
    iou = np.zeros((4, 4), np.float32)
    iou[0, 1] = iou[1, 0] = 0.6
    iou[1, 2] = iou[2, 1] = 0.9
    assert select_segments(iou, iou > 0.49) == [False, True, False, False]
    rng = np.random.default_rng(8)
    for _ in range(30):
        n = 7
        iou = np.where(rng.random((n, n)) < 0.3, rng.uniform(0.5, 1.0, (n, n)), 0).astype(np.float32)
        iou = np.triu(iou, 1)
        iou = iou + iou.T
        conflict = iou > 0.49
        weight = 2 * iou.sum(0) - 1
        best = max((sum(weight[list(c)]) for r in range(n + 1) for c in combinations(range(n), r)
                    if not any(conflict[i, j] for i in c for j in c)), default=0.0)
        chosen = select_segments(iou, conflict)
        picked = [i for i in range(n) if chosen[i]]
        assert not any(conflict[i, j] for i in picked for j in picked)
        assert math.isclose(max(sum(weight[picked]), 0.0), best, abs_tol=1e-5)


def test_vote_keeps_the_best_supported_projection_and_drops_a_lone_detection(tiny_net):
    """Frames 0-2: the square moves 2 px a frame; frame 1 also has a spurious blob. With projections
    that keep masks in place, square 1 has the most support (IoU 0.82 with both others; squares 0
    and 2 share only 0.67) and wins; the blob, seen once, has weight -1 and is dropped."""
    tracker = tiny_tracker(tiny_net, size=-1)
    identity_alignment(tracker)
    clip = list(square_clip(3))
    blob = np.zeros((1, 60, 90), bool)
    blob[45:55, 70:85] = True
    i, rgb, masks, scores = clip[1]
    clip[1] = (i, rgb, np.concatenate([masks, blob]), np.array([0.9, 0.95]))
    out = run(tracker, clip)
    from tram_engine.people.paper.deva_track import segment_boxes

    assert [k for k, _ in out] == [0, 1, 2]
    boxes = segment_boxes(out[0][1])
    assert list(boxes) == [1] and boxes[1].tolist() == [12.0, 20.0, 31.0, 39.0]      # frame 1's square
    assert len(tracker.objects) == 1


def test_merge_matches_by_iou_adds_new_objects_and_counts_misses(tiny_net):
    from tram_engine.people.paper.deva_track import _Object

    tracker = tiny_tracker(tiny_net, max_missed_detection_count=1)
    tracker.objects = [_Object(1), _Object(2)]
    tracker.created = 2
    forward = torch.zeros(16, 16, dtype=torch.int64)
    forward[0:8, 0:8] = 1                          # track 1; track 2 has vanished (empty)
    new = torch.zeros(16, 16, dtype=torch.int64)
    new[0:8, 1:8] = 1                              # IoU 56 / 64 with track 1
    new[10:14, 10:16] = 2                          # nowhere tracked: a new object
    merged = tracker._merge(forward, new, [1, 2])
    assert [o.id for o in tracker.objects] == [1, 2, 3] and [o.missed for o in tracker.objects] == [0, 1, 0]
    assert int(merged[0].sum()) == 64 and int(merged[1].sum()) == 0 and int(merged[2].sum()) == 24
    tracker.objects[1].missed = 2                  # a second miss in a row: deleted
    kept = tracker._drop_missing(merged)
    assert [o.id for o in tracker.objects] == [1, 3] and kept.shape == (2, 16, 16)
    # at the object limit, new segments are refused
    tracker.settings = type(tracker.settings)(max_num_objects=2)
    with pytest.warns(RuntimeWarning, match="more than 2 objects"):
        tracker._merge(forward, new, [2])
    assert [o.id for o in tracker.objects] == [1, 3]


def test_moving_square_end_to_end_with_random_weights(tiny_net):
    """Plumbing on 12 frames, detections from frame 5: frames 0-4 stay empty, the object appears at
    detection frame 5 (the vote over 5-7 picks frame 6's square, as above), every frame comes out
    once and in order at the source size, with output lagging by the voting window."""
    from tram_engine.people.paper.deva_track import segment_boxes

    tracker = tiny_tracker(tiny_net)
    identity_alignment(tracker)
    lags = []
    out = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for i, rgb, masks, scores in square_clip(12, start_detecting=5):
            done = tracker.step(i, rgb, masks, scores)
            lags += [i - k for k, _ in done]
            out += done
        out += tracker.finish()
    assert [k for k, _ in out] == list(range(12))
    assert max(lags) == 2 and [k for k, _ in out[-2:]] == [10, 11]        # 10-11 wait for a vote, then flush
    assert all(label.shape == (60, 90) and label.dtype == np.uint16 for _, label in out)
    assert all(not label.any() for _, label in out[:5])
    # frame 6's square (x 22-41; frame 5's is 20-39), within a pixel of the 48 px round trip
    assert np.abs(segment_boxes(out[5][1])[1] - [22, 20, 41, 39]).max() <= 1
    assert all(set(np.unique(label)) <= {0, 1} for _, label in out)
    assert len(tracker.buffer) == 0 and not tracker.cache
    # memory stayed bounded: working memory <= max_mid_term_frames frames, the rest as prototypes
    frame_tokens = tracker.memory.frame_tokens
    assert tracker.memory.work.size(0) < 3 * frame_tokens


def test_no_detections_gives_empty_label_maps_and_order_is_enforced(tiny_net):
    tracker = tiny_tracker(tiny_net)
    out = run(tracker, square_clip(7, start_detecting=99))
    assert [k for k, _ in out] == list(range(7)) and not any(label.any() for _, label in out)
    assert tracker.objects == []
    with pytest.raises(ValueError, match="in order"):
        tracker.step(9, np.zeros((60, 90, 3), np.uint8), np.zeros((0, 60, 90), bool), np.zeros(0))


def test_reduced_precision_runs_under_autocast(tiny_net):
    """bf16 autocast (as TRAM's amp on CUDA): the network in bf16, logits, aggregation and memory in float32."""
    from tram_engine.people.paper.deva_track import DevaTracker

    tracker = tiny_tracker(tiny_net)
    tracker = DevaTracker(tiny_net, settings=tracker.settings, precision="bf16")
    out = run(tracker, square_clip(4))
    assert [k for k, _ in out] == [0, 1, 2, 3] and all(label.dtype == np.uint16 for _, label in out)
    assert tracker.memory.work.key[0].dtype == torch.float32
    with pytest.raises(ValueError, match="precision"):
        DevaTracker(tiny_net, precision="int8")


def test_tracker_loads_the_released_layout(tmp_path):
    from tram_engine.people.paper.deva_track import DevaTracker

    state = state_dict_from_manifest("deva_propagation")
    path = write_checkpoint(tmp_path / "DEVA-propagation.pth", state, None)
    tracker = DevaTracker.from_checkpoint(path)
    assert torch.equal(tracker.network.state_dict()["key_proj.d_proj.weight"], state["key_proj.d_proj.weight"])
    assert tracker.settings.detection_every == 5 and tracker.settings.memory.top_k == 30


# --- TRAM's association --------------------------------------------------------------------------------------

def test_association_by_hand():
    """IoU of [10,10,50,90] with [12,8,52,92]: 38*80 / (3200 + 3360 - 3040) = 0.864."""
    from tram_engine.people.paper.deva_track import associate, box_iou

    assert box_iou(np.array([[12, 8, 52, 92]]), np.array([[10, 10, 50, 90]]))[0, 0] == pytest.approx(3040 / 3520)
    person, far = [10, 10, 50, 90], [100, 100, 150, 200]
    dets = [np.array([[12, 8, 52, 92, 0.9], [100, 100, 150, 200, 0.95]]),
            np.array([[11, 10, 51, 90, 0.4], [14, 10, 54, 90, 0.9]]),     # best IoU (0.95) scores 0.4: no
            np.array([[30, 10, 70, 90, 0.9]]),                            # IoU 1/3
            np.array([[12, 8, 52, 92, 0.9], [100, 100, 150, 200, 0.95]]),
            np.zeros((0, 5))]
    tracks = [{1: person}, {1: person}, {1: person}, {2: far}, {1: person, 2: far}]
    out = associate(tracks, dets)
    flags1, boxes1 = out[1]
    flags2, boxes2 = out[2]
    assert flags1.tolist() == [True, False, False, False, False]
    assert flags2.tolist() == [False, False, False, True, False]
    assert boxes1[0].tolist() == pytest.approx([12, 8, 52, 92, 0.9]) and not boxes1[1:].any()
    assert boxes2[3].tolist() == pytest.approx([100, 100, 150, 200, 0.95]) and not boxes2[[0, 1, 2, 4]].any()
    with pytest.raises(ValueError, match="frames"):
        associate(tracks, dets[:4])


def test_association_of_tracked_label_maps(tiny_net):
    """From label maps to det flags: the tracked square matches a hand-made ViTDet box where it is,
    and not a box beside it or one scored 0.5."""
    from tram_engine.people.paper.deva_track import associate, segment_boxes

    label = np.zeros((60, 90), np.uint16)
    label[20:40, 10:30] = 1
    boxes = [segment_boxes(label), segment_boxes(label), segment_boxes(label)]
    assert boxes[0][1].tolist() == [10.0, 20.0, 29.0, 39.0]
    dets = [np.array([[10, 20, 30, 40, 0.85]]), np.array([[40, 20, 60, 40, 0.99]]), np.array([[10, 20, 30, 40, 0.5]])]
    flags, det_boxes = associate(boxes, dets)[1]
    assert flags.tolist() == [True, False, False] and det_boxes[0, 4] == pytest.approx(0.85)
