"""The masked DROID-SLAM driver's plumbing, with a randomly initialised DroidNet.

Random weights cannot track, so these tests check structure, not accuracy: the SLAM size rule,
input and confidence masking, that every frame gets a finite pose, the static path and the focal
search's bookkeeping. Where the driver's decisions depend on the flow head, its last layer is set
by hand: zero output (no image motion: the motion filter never adds a second keyframe) or a
constant 3 px (every frame moves more than the 2.4 px filter threshold). Trajectory accuracy with
the real droid.pth is unverified here. Frames run at a small SLAM size (120 x 64) with a 4-keyframe
warmup and short global BAs to keep this fast.
"""

from __future__ import annotations

import importlib.util
import os

import numpy as np
import pytest
import torch
from helpers.droid import constant_flow_net
from conftest import shared_data

from tram_engine.camera.base import CameraEstimate
from tram_engine.camera.droid import lie, slam, stage
from tram_engine.camera.droid.net import DroidNet

AREA = 64 * 128


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _tiny(preset):
    shared_data("human_motion", "amass_sample_human_body_prior", "amass_sample.npz")
    if not os.environ.get("TRAM_BLENDER_PYTHON") and importlib.util.find_spec("bpy") is None:
        pytest.skip("no renderer: the PyPI bpy module (or $TRAM_BLENDER_PYTHON) is needed")
    from tram_engine.bench import _frames, _masks
    from tram_engine.synth import SynthSettings, load_ground_truth, synthesize

    gt = load_ground_truth(synthesize(SynthSettings(seed=0, frames=48, width=320, height=180, preset=preset)))
    return gt, _frames(gt.video), _masks(gt)




def test_slam_size_rule():
    assert stage.slam_size(1080, 1920)[2:] == (328, 584)
    assert stage.slam_size(360, 640)[2:] == (328, 584)
    assert stage.slam_size(480, 640)[2:] == (384, 512)
    h1, w1, H, W = stage.slam_size(1000, 700)
    assert (H % 8, W % 8) == (0, 0) and h1 - H < 8 and w1 - W < 8 and H > W


def test_prepare_blacks_out_person_pixels_and_marks_person_cells():
    frame = np.full((180, 320, 3), 200, np.uint8)
    mask = np.zeros((180, 320), np.uint8)
    mask[:, :160] = 1                               # left half is a person
    images, cells, (H0, W0, h1, w1, H, W) = stage.prepare([frame], [mask], AREA)
    assert images.shape == (1, 3, H, W) and cells.shape == (1, H // 8, W // 8)
    left = images[0, :, :, : W // 2 - 1]
    right = images[0, :, :, W // 2 + 1:]
    assert int(left.max()) == 0 and int(right.min()) == 200
    assert cells[0, :, : W // 16].all() and not cells[0, :, W // 16 + 1:].any()


def test_mask_weights_zeroes_only_source_person_cells():
    cells = torch.zeros(3, 4, 5, dtype=torch.bool)
    cells[1, 0, 0] = True
    w = torch.rand(2, 4, 5, 2) + 0.1
    out = slam.mask_weights(w, cells, torch.tensor([1, 2]))
    assert (out[0, 0, 0] == 0).all() and torch.equal(out[0].flatten()[2:], w[0].flatten()[2:])
    assert torch.equal(out[1], w[1])                # edge from keyframe 2: its own (empty) mask


def test_static_clip_gives_identity_poses_without_slam():
    gt, frames, masks = _tiny("static")
    est = stage.estimate(frames, masks, net=constant_flow_net(0.0), options=slam.SlamOptions(area=AREA), start=5)
    assert isinstance(est, CameraEstimate) and est.static
    assert est.R.shape == (48, 3, 3) and np.allclose(est.R, np.eye(3)) and np.allclose(est.t, 0)
    assert est.focal_source == "default" and est.intrinsics[0] == 320 and est.keyframes == [5]


def test_moving_clip_every_frame_gets_a_pose_and_person_cells_carry_no_weight():
    gt, frames, masks = _tiny("walk-along")
    n = 10
    net = constant_flow_net(3.0)
    options = slam.SlamOptions(area=AREA, warmup=4, backend_steps=(1, 1))
    images, cells, _ = stage.prepare(frames[:n], masks[:n], AREA)
    assert cells.any()
    K8 = torch.tensor([288.0, 288.0, 160.0, 90.0]) * 0.4 / 8
    run, poses = slam.run_slam(net, images, cells, K8, options)
    assert poses.shape == (n, 7) and torch.isfinite(poses).all()
    assert torch.allclose(poses[:, 3:].norm(dim=-1), torch.ones(n), atol=1e-4)
    assert run.count >= 2 and run.initialized and run.stats["update_calls"] > 0
    assert run.tstamp == sorted(run.tstamp) and run.tstamp[0] == 0
    # TRAM's masking: the final graph's confidences are zero on every source person cell
    e = run.edges
    person = run.cells[e.ii]
    assert person.any()
    assert float(e.weight[person].abs().max()) == 0.0 and float(e.weight[~person].min()) > 0
    up = run.upsampled_depths()
    assert up.shape == (run.count, 64, 120) and torch.isfinite(up).all()


def test_focal_search_and_estimate_outputs():
    gt, frames, masks = _tiny("walk-along")
    n = 12
    est = stage.estimate(frames[:n], masks[:n], net=constant_flow_net(3.0),
                        options=slam.SlamOptions(area=AREA, warmup=4, backend_steps=(1, 1)), start=100)
    assert not est.static and est.R.shape == (n, 3, 3) and est.t.shape == (n, 3)
    assert np.allclose(est.R @ est.R.transpose(0, 2, 1), np.eye(3), atol=1e-5)
    search = est.stats["focal_search"]
    assert sorted(search) == [320.0] + [float(f) for f in range(500, 1401, 100)]
    best = min(search, key=search.get)
    assert est.focal_source == "estimated:reprojection-search"
    assert tuple(est.intrinsics) == (best, best, 160.0, 90.0)
    assert est.keyframes[0] == 100 and all(100 <= k < 100 + n for k in est.keyframes)
    assert len(est.keyframe_depths) == len(est.keyframes)
    frame, uv, depth = est.keyframe_depths[0]
    assert frame == est.keyframes[0] and uv.shape == (len(depth), 2) and (depth > 0).all()
    assert uv[:, 0].max() < 320 and uv[:, 1].max() < 180
    # scene points for the floor fit: keyframe samples off the person, in the estimate's own world
    assert est.points.ndim == 2 and est.points.shape[1] == 3 and np.isfinite(est.points).all()
    assert 0 < len(est.points) < sum(len(d) for _, _, d in est.keyframe_depths)   # person samples left out
    fx, fy, cx, cy = est.intrinsics
    f = frame - 100
    cam = np.stack([(uv[:, 0] - cx) / fx, (uv[:, 1] - cy) / fy, np.ones(len(uv))], -1) * depth[:, None]
    world = cam @ est.R[f].T + est.t[f]
    gap = np.linalg.norm(world - est.points[0], axis=1).min()
    assert gap <= 1e-6 * max(1.0, float(np.abs(est.points[0]).max()))
    # the shared camera-stage steps accept it: gravity/floor alignment, then TRAM's depth scale
    from tram_engine.camera.gravity import align_to_gravity
    from tram_engine.camera.pipeline import apply_depth_scale

    align_to_gravity(est)
    assert np.isfinite(est.t).all() and np.isfinite(est.points).all()
    depth_maps = {100 + int(k): d for k, d in zip(gt.keyframes, gt.depth) if k < n}
    apply_depth_scale(est, depth_maps, masks[:n], "depth:ground-truth")
    assert est.scale_source == "depth:ground-truth" and est.scale > 0
    # a known focal length skips the search
    class Record:
        def __init__(self):
            self.calls = []

        def progress(self, stage, done, total, message=""):
            self.calls.append((stage, done, total, message))

    record = Record()
    known = stage.estimate(frames[:n], masks[:n], net=constant_flow_net(3.0), focal=400.0, reporter=record,
                          options=slam.SlamOptions(area=AREA, warmup=4, backend_steps=(1, 1)))
    assert known.focal_source == "user" and known.stats["focal_search"] == {} and known.intrinsics[0] == 400.0
    assert [c[1] for c in record.calls if c[3].startswith("tracking")] == list(range(1, n + 1))
    assert record.calls[-1][:3] == ("camera", n, n) and not any("focal search" in c[3] for c in record.calls)


def _line_state(n=10, options=None):
    """n keyframes 0.2 apart along x, unit disparity, fx/8 = 10: frame distance = 2 |i - j| px."""
    s = slam.DroidSLAM(DroidNet().eval(), torch.tensor([10.0, 10.0, 6.0, 4.0]), options)
    s.poses = lie.identity((n,))
    s.poses[:, 0] = -0.2 * torch.arange(n)
    s.disps = torch.ones(n, 8, 12)
    s.fmaps, s.hidden, s.inp = (torch.randn(n, 128, 8, 12) for _ in range(3))
    s.cells = torch.zeros(n, 8, 12, dtype=torch.bool)
    s.eta, s.upmask = torch.zeros(n, 8, 12), torch.zeros(n, 576, 8, 12)
    s.up_disps = s.disps.clone()
    s.tstamp = list(range(0, 3 * n, 3))
    s.max_factors = 1000
    return s


def test_proximity_edges_neighbours_threshold_and_suppression():
    s = _line_state()
    assert torch.allclose(s.distance([0, 2], [3, 9]), torch.tensor([6.0, 14.0]))
    s.proximity_edges(0, 0, rad=2, nms=1, thresh=7.0)
    near = {(i, j) for i in range(10) for j in range(10) if 0 < abs(i - j) <= 3}
    assert set(zip(s.edges.ii.tolist(), s.edges.jj.tolist())) == near
    # a threshold above 8 px adds every 4-apart pair (both ways); none of them suppresses another
    s = _line_state()
    s.proximity_edges(0, 0, rad=2, nms=1, thresh=9.0)
    got = set(zip(s.edges.ii.tolist(), s.edges.jj.tolist()))
    assert got == near | {(i, j) for i in range(10) for j in range(10) if abs(i - j) == 4}
    # an existing edge suppresses its neighbourhood: (9, 4) keeps (8, 4) and (9, 5) out; each chosen
    # 4-apart pair suppresses the 5-apart pair next to it, so no 5-apart pair gets in at 11 px
    s = _line_state()
    s.add_edges([9], [4])
    s.proximity_edges(0, 0, rad=2, nms=1, thresh=11.0)
    got = set(zip(s.edges.ii.tolist(), s.edges.jj.tolist()))
    four = {(i, j) for i in range(10) for j in range(10) if abs(i - j) == 4}
    assert got == (near | four | {(9, 4)}) - {(8, 4), (4, 8), (9, 5), (5, 9)}


def test_edge_budget_stops_proposals_and_retires_edges_by_age():
    s = _line_state()
    s.max_factors = 48                 # the 48 neighbour edges of 10 keyframes fill the frontend's budget
    s.proximity_edges(0, 0, rad=2, nms=1, thresh=9.0)
    assert len(s.edges.ii) == 50       # one far pair gets in before the budget check stops the loop
    s.edges.age = torch.arange(50)
    s.add_edges([0, 9], [9, 0], remove=True)
    # DROID's rule: positions whose age rank is >= 48 - 2 are retired, here the 4 oldest
    assert len(s.edges.ii) == 48 and len(s.inactive.ii) == 4
    assert s.inactive.age.tolist() == [46, 47, 48, 49]
    s.add_edges([0], [9])              # already active: not added twice
    s.add_edges(s.inactive.ii[:1], s.inactive.jj[:1])   # retired: not added again either
    assert len(s.edges.ii) == 48


def test_removing_a_keyframe_drops_its_edges_and_renumbers():
    s = _line_state()
    s.add_edges([0, 3, 5, 8], [3, 5, 8, 9])
    s.retire_edges(s.edges.ii == 0)                     # (0 -> 3) becomes inactive
    s._remove_keyframe(3)
    assert s.count == 9 and s.tstamp == [0, 3, 6, 12, 15, 18, 21, 24, 27]
    assert list(zip(s.edges.ii.tolist(), s.edges.jj.tolist())) == [(4, 7), (7, 8)]
    assert len(s.inactive.ii) == 0
    assert torch.allclose(s.poses[3, 0], torch.tensor(-0.8))


def test_global_ba_normalises_mean_disparity_to_one():
    s = _line_state(4)
    s.disps = s.disps * 4.0
    s.poses[:, :3] *= 0.25
    before = s.distance([0], [3])
    s.opt = slam.SlamOptions(backend_steps=(0,))
    s.global_ba(0)
    assert abs(float(s.disps.mean()) - 1.0) < 1e-6
    assert torch.allclose(s.distance([0], [3]), before)  # the same scene, rescaled
    assert len(s.edges.ii) > 0 and s.edges.corr == []


def test_filler_interpolates_between_keyframes_and_holds_after_the_last():
    """With a zero flow revision the targets are the current reprojections, so the motion-only BA
    has nothing to correct: the filler's output is its SE(3) interpolation of the keyframe poses."""
    s = _line_state(3)
    s.net = constant_flow_net(0.0)
    s.tstamp = [0, 4, 8]
    s.poses[2] = lie.compose(lie.exp(torch.tensor([0.0, 0.0, 0.0, 0.0, 0.2, 0.0])), s.poses[2])
    images = torch.randint(0, 255, (11, 3, 64, 96), dtype=torch.uint8)
    out = s.fill(images, chunk=5)
    assert out.shape == (11, 7)
    for k, t in enumerate(s.tstamp):
        assert torch.allclose(lie.to_matrix(out[t]), lie.to_matrix(s.poses[k]), atol=1e-5)
    mid = lie.interpolate(s.poses[1], s.poses[2], torch.tensor(0.5))
    assert torch.allclose(lie.to_matrix(out[6]), lie.to_matrix(mid), atol=1e-4)
    assert torch.allclose(out[1, 0], torch.tensor(-0.05), atol=1e-4)            # a quarter of the way
    for t in (9, 10):                                                               # after the last keyframe
        assert torch.allclose(lie.to_matrix(out[t]), lie.to_matrix(s.poses[2]), atol=1e-5)


def test_low_memory_frontend_update_matches_the_stored_volumes():
    states = []
    for low in (False, True):
        torch.manual_seed(3)
        s = _line_state(5, slam.SlamOptions(low_memory=low))
        s.add_edges([0, 1, 2, 3, 4, 2], [1, 2, 3, 4, 3, 0])
        assert (len(s.edges.corr) == 6) != low
        with torch.no_grad():
            s.update(t0=1, ba_iters=1)
        states.append(s)
    a, b = states
    assert torch.allclose(a.edges.target, b.edges.target, atol=1e-4)
    assert torch.allclose(a.edges.weight, b.edges.weight, atol=1e-5)
    assert torch.allclose(a.eta, b.eta, atol=1e-6) and torch.allclose(a.poses, b.poses, atol=1e-5)


def test_the_camera_stage_runs_droid_from_a_weights_file(tmp_path):
    """`estimate_camera(backend="paper")` loads droid.pth as TRAM stores it (DDP prefix, 3-row heads)."""
    from tram_engine.camera import estimate_camera

    state = {f"module.{k}": v for k, v in constant_flow_net(0.0).state_dict().items()}
    for head in ("update.weight.2", "update.delta.2"):
        for part in ("weight", "bias"):
            key = f"module.{head}.{part}"
            state[key] = torch.cat([state[key], state[key][:1]])      # the released file's extra row
    torch.save(state, tmp_path / "droid.pth")
    _, frames, masks = _tiny("static")
    est = estimate_camera(frames, masks, backend="paper", weights=tmp_path / "droid.pth", device="cpu")
    assert est.static and est.stats["backend"] == "paper:masked-droid-slam"
    assert np.allclose(est.R, est.R[0]) and est.num_frames == len(frames)   # one pose, levelled by gravity
