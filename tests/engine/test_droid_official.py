"""Ten details where TRAM's vendored DROID-SLAM decides something a plain reading would not, each
pinned from the official code (file:line in thirdparty/DROID-SLAM, TRAM 4861c11):

1 keyframe 0's context is channel 0 broadcast (motion_filter.py:69); 2 the edge proposal passes over
suppressed candidates (factor_graph.py:374); 3 the BA back-substitution leaves out the first free
pose (droid_kernels.cu:1105); 4 frame distance validity and normalisation (:613, :633); 5 z < 0.1 is
projected as z = 1 (projective_ops.py:44); 6 masks by antialiased bilinear resize and round
(lib/camera/slam_utils.py:111); 7 the filler's repeated edge (trajectory_filler.py:73); 8 disps_up
before the global BA's last step (factor_graph.py:296); 9 one clamp after all iterations and a zero
step on a failed Cholesky (depth_video.py:197); 10 fp16 autocast storage and the 512-keyframe buffer.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from helpers.droid import constant_flow_net

from tram_engine.camera.droid import ba, lie, projective, slam, stage
from tram_engine.camera.droid.net import DroidNet, convex_upsample

pytestmark = pytest.mark.usefixtures("one_torch_thread")
K8 = torch.tensor([10.0, 10.0, 6.0, 4.0])




def _images(n, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randint(0, 255, (n, 3, 64, 96), dtype=torch.uint8, generator=g)


def _state(n, options=None):
    """n keyframes 0.2 apart along x, unit disparity, at 1/8 of a 96 x 64 image."""
    s = slam.DroidSLAM(constant_flow_net(0.0), K8, options)
    s.poses = lie.identity((n,))
    s.poses[:, 0] = -0.2 * torch.arange(n)
    s.disps = torch.ones(n, 8, 12)
    s.up_disps = s.disps.clone()
    s.fmaps, s.hidden, s.inp = (torch.randn(n, 128, 8, 12) for _ in range(3))
    s.cells = torch.zeros(n, 8, 12, dtype=torch.bool)
    s.eta, s.upmask = torch.zeros(n, 8, 12), torch.zeros(n, 576, 8, 12)
    return s


# 1 ---------------------------------------------------------------------------------------------

def test_keyframe_zero_keeps_channel_zero_of_its_context_and_the_filter_reads_the_full_maps(monkeypatch):
    net = constant_flow_net(3.0)                      # 3 px of flow everywhere: every frame is a keyframe
    s = slam.DroidSLAM(net, K8)
    images, cells = _images(2), torch.zeros(2, 8, 12, dtype=torch.bool)
    seen = []
    forward = net.update.gru.forward
    monkeypatch.setattr(net.update.gru, "forward", lambda h, *x: (seen.append(h.clone()), forward(h, *x))[1])
    with torch.no_grad():
        _, hidden0, inp0 = s.encode(images[0])
        _, hidden1, inp1 = s.encode(images[1])
        assert s.motion_filter(0, images[0], cells[0]) and s.motion_filter(1, images[1], cells[1])
    assert torch.equal(s.hidden[0], hidden0[0, :1].expand(128, 8, 12))
    assert torch.equal(s.inp[0], inp0[0, :1].expand(128, 8, 12))
    assert not torch.allclose(s.hidden[0], hidden0[0])           # the channels really differ
    assert torch.equal(s.hidden[1], hidden1[0]) and torch.equal(s.inp[1], inp1[0])
    assert torch.equal(seen[0], hidden0)                         # the filter used keyframe 0's full map


# 2 ---------------------------------------------------------------------------------------------

def test_edge_proposal_passes_over_a_suppressed_candidate_and_goes_on(monkeypatch):
    s = slam.DroidSLAM(DroidNet().eval(), K8)
    s.tstamp, s.max_factors = list(range(8)), 1000
    table = {(6, 2): 1.0, (6, 3): 2.0, (7, 0): 3.0}           # everything else 50: over the threshold
    monkeypatch.setattr(s, "distance", lambda ii, jj, beta=None: torch.tensor(
        [table.get((int(i), int(j)), 50.0) for i, j in zip(ii, jj)]))
    got = []
    monkeypatch.setattr(s, "add_edges", lambda a, b, remove=False: got.extend(zip(a, b)))
    s.proximity_edges(0, 0, rad=1, nms=1, thresh=16.0)
    chosen = {e for e in got if abs(e[0] - e[1]) > 2}
    # (6, 2) suppresses (6, 3), which sorts next; the loop goes on to (7, 0)
    assert chosen == {(6, 2), (2, 6), (7, 0), (0, 7)}


# 3 ---------------------------------------------------------------------------------------------

def _dense_reference_step(poses, disps, K, targets, weights, eta, ii, jj, t0, lm, ep, skip_first=True):
    """The official step written densely: Schur complement, damping of the reduced system, then
    dz = C^-1 (w - E^T dx) with the first free pose's dx left out."""
    N, h, w = disps.shape
    n = N - t0
    coords, valid, Ji, Jj, Jz = projective.reproject(poses, disps, K, ii, jj, jacobians=True,
                                                     min_depth=projective.BA_MIN_DEPTH)
    r = (targets - coords).reshape(-1)
    wt = (1e-3 * weights * valid[..., None]).reshape(-1)
    rows = r.numel()
    Jp = torch.zeros(rows, 6 * n, dtype=r.dtype)
    Jd = torch.zeros(rows, N * h * w, dtype=r.dtype)
    E = len(ii)
    per_edge = h * w * 2
    for e in range(E):
        sl = slice(e * per_edge, (e + 1) * per_edge)
        i, j = int(ii[e]), int(jj[e])
        if i >= t0:
            Jp[sl, 6 * (i - t0):6 * (i - t0 + 1)] += Ji[e].reshape(-1, 6)
        if j >= t0:
            Jp[sl, 6 * (j - t0):6 * (j - t0 + 1)] += Jj[e].reshape(-1, 6)
        pix = torch.arange(h * w).repeat_interleave(2)
        Jd[torch.arange(sl.start, sl.stop), i * h * w + pix] = Jz[e].reshape(-1)
    B = Jp.T @ (wt[:, None] * Jp)
    Ec = Jp.T @ (wt[:, None] * Jd)
    C = (Jd * Jd * wt[:, None]).sum(0) + 0.2 * eta.reshape(-1) + 1e-7
    v, wz = Jp.T @ (wt * r), Jd.T @ (wt * r)
    S = B - (Ec / C) @ Ec.T
    y = v - Ec @ (wz / C)
    dx = torch.linalg.solve(S + torch.diag(ep + lm * torch.diagonal(S)), y)
    dx_back = dx.clone()
    if skip_first:
        dx_back[:6] = 0
    dz = (wz - Ec.T @ dx_back) / C
    return dx.reshape(n, 6), disps + dz.reshape(N, h, w)


def _tiny_ba(seed=0):
    g = torch.Generator().manual_seed(seed)
    D = torch.float64
    N, h, w = 3, 3, 4
    K = torch.tensor([[8.0, 8.0, 2.0, 1.5]], dtype=D).repeat(N, 1)
    truth = lie.identity((N,), D)
    truth[1, 0], truth[2, 0], truth[2, 1] = -0.3, -0.6, 0.1
    disps_true = 0.5 + torch.rand(N, h, w, dtype=D, generator=g)
    ii, jj = zip(*[(i, j) for i in range(N) for j in range(N) if i != j])
    ii, jj = torch.tensor(ii), torch.tensor(jj)
    targets = projective.reproject(truth, disps_true, K, ii, jj)[0] + 0.05 * torch.randn(len(ii), h, w, 2, dtype=D,
                                                                                          generator=g)
    poses = lie.compose(lie.exp(0.02 * torch.randn(N, 6, dtype=D, generator=g)), truth)
    poses[0] = truth[0]
    disps = disps_true * (1 + 0.2 * torch.rand(N, h, w, dtype=D, generator=g))
    weights = torch.rand(len(ii), h, w, 2, dtype=D, generator=g)
    eta = 0.01 * torch.rand(N, h, w, dtype=D, generator=g)
    return poses, disps, K, targets, weights, eta, ii, jj


def test_back_substitution_leaves_out_the_first_free_pose():
    poses, disps, K, targets, weights, eta, ii, jj = _tiny_ba()
    new_poses, new_disps = ba.gauss_newton_step(poses, disps, K, targets, weights, eta, ii, jj, 1, 3, 1e-4, 0.1)
    dx, expected = _dense_reference_step(poses, disps, K, targets, weights, eta, ii, jj, 1, 1e-4, 0.1)
    _, with_first = _dense_reference_step(poses, disps, K, targets, weights, eta, ii, jj, 1, 1e-4, 0.1,
                                          skip_first=False)
    assert torch.allclose(new_disps, expected, atol=1e-9, rtol=0)
    assert (with_first - expected).abs().max() > 1e-3           # the rule changes the disparities
    assert torch.allclose(new_poses[1:], lie.normalize(lie.retract(poses[1:], dx)), atol=1e-12)
    assert torch.equal(new_poses[0], poses[0])


# 4 ---------------------------------------------------------------------------------------------

def _kernel_distance(poses, disps, K, i, j, beta):
    """droid_kernels.cu frame_distance_kernel, one pixel at a time."""
    T = projective.relative(poses, torch.tensor([i]), torch.tensor([j]))[0]
    R = lie.quat_to_matrix(T[3:]).numpy()
    t = T[:3].numpy()
    fx, fy, cx, cy = K[0].tolist()
    accum = valid = total = 0.0
    h, w = disps.shape[1:]
    for v in range(h):
        for u in range(w):
            X = np.array([(u - cx) / fx, (v - cy) / fy, 1.0])
            d = float(disps[i, v, u])
            for Xj, wgt in ((R @ X + d * t, beta), (X + d * t, 1 - beta)):
                total += wgt
                if Xj[2] > 0.25:
                    flow = np.hypot(fx * Xj[0] / Xj[2] + cx - u, fy * Xj[1] / Xj[2] + cy - v)
                    accum += wgt * flow
                    valid += wgt
    return 1000.0 if valid / (total + 1e-8) < 0.75 else accum / valid


def test_frame_distance_counts_each_flow_where_its_own_depth_is_valid():
    D = torch.float64
    K = torch.tensor([[6.0, 6.0, 5.5, 3.5]], dtype=D).repeat(2, 1)
    g = torch.Generator().manual_seed(4)
    disps = 0.2 + 2.0 * torch.rand(2, 8, 12, dtype=D, generator=g)
    partial = 0
    # yaw 0.9: 44 % of the full-motion points fall behind, none of the translation-only ones
    for yaw, tz, expect_1000 in ((0.9, -0.1, False), (0.6, -0.3, False), (0.4, -0.45, True)):
        poses = lie.identity((2,), D)
        poses[1] = lie.exp(torch.tensor([0.3, 0.0, tz, 0.0, yaw, 0.0], dtype=D))
        ours = float(projective.frame_distance(poses, disps, K, torch.tensor([0]), torch.tensor([1]), beta=0.3))
        ref = _kernel_distance(poses, disps, K, 0, 1, 0.3)
        assert ours == pytest.approx(ref, rel=1e-9)
        assert (ref == 1000.0) == expect_1000
        P = projective.transform(projective.relative(poses, torch.tensor([0]), torch.tensor([1])),
                                 projective.unproject(disps[:1], K[:1]))
        partial += int(0 < int((P[..., 2] <= 0.25).sum()) and ref != 1000.0)
    assert partial == 2                  # pixels were left out of a distance that still counts


# 5 ---------------------------------------------------------------------------------------------

def test_points_nearer_than_a_tenth_are_projected_as_if_at_depth_one():
    K = torch.tensor([[10.0, 20.0, 3.0, 4.0]])
    P = torch.tensor([[[[0.5, 0.25, 0.05, 1.0], [0.5, 0.25, -2.0, 1.0], [0.5, 0.25, 0.2, 1.0]]]])
    uv = projective.project(P, K)[0, 0]
    assert uv.tolist() == [[8.0, 9.0], [8.0, 9.0], [28.0, 29.0]]


# 6 ---------------------------------------------------------------------------------------------

def _aa_bilinear(n_in, n_out):
    """Antialiased bilinear (triangle filter widened by the scale, PIL's scheme) as a matrix."""
    scale = n_in / n_out
    support = max(scale, 1.0)
    M = np.zeros((n_out, n_in))
    for o in range(n_out):
        centre = (o + 0.5) * scale
        lo, hi = max(int(centre - support + 0.5), 0), min(int(centre + support + 0.5), n_in)
        wts = np.array([max(0.0, 1 - abs((j - centre + 0.5) / support)) for j in range(lo, hi)])
        M[o, lo:hi] = wts / wts.sum()
    return M


def test_masks_are_resampled_by_antialiased_bilinear_and_rounded_half_to_even():
    rng = np.random.default_rng(0)
    mask = (rng.random((90, 160)) < 0.5).astype(np.uint8)
    mask[20:70, 40:100] = 1
    for size in ((41, 72), (5, 9)):
        interp = _aa_bilinear(90, size[0]) @ mask @ _aa_bilinear(160, size[1]).T
        got = stage.resample_mask(mask, size)
        clear = np.abs(interp - 0.5) > 1e-6
        assert clear.mean() > 0.95
        np.testing.assert_array_equal(got[clear], np.round(interp[clear]) > 0)
    # 8 -> 4 columns: taps 1..4 weigh 1/8, 3/8, 3/8, 1/8, so a person on columns 1 and 2 is exactly half
    half = np.zeros((3, 8), np.uint8)
    half[:, 1:3] = 1
    assert not stage.resample_mask(half, (3, 4))[:, 1].any()
    half[:, 3] = 1
    assert stage.resample_mask(half, (3, 4))[:, 1].all()


# 7 ---------------------------------------------------------------------------------------------

def test_the_filler_adds_the_edge_from_the_last_keyframe_once(monkeypatch):
    ii, jj = slam.filler_edges(torch.tensor([0, 0, 1, 1]), torch.tensor([1, 1, 1, 1]), torch.tensor([5, 6, 7, 8]))
    assert list(zip(ii.tolist(), jj.tolist())) == [(0, 5), (0, 6), (1, 7), (1, 8), (1, 5), (1, 6)]
    s = _state(2)
    s.tstamp = [0, 4]
    sizes = []
    update = s.net.update.forward
    monkeypatch.setattr(s.net.update, "forward", lambda net, *a: (sizes.append(len(net)), update(net, *a))[1])
    with torch.no_grad():
        s.fill(_images(8), chunk=8)
    assert sizes == [4 * 2 + 4] * 6        # frames 0-3: two keyframes each; 4-7: the last keyframe once


# 8 ---------------------------------------------------------------------------------------------

def test_upsampled_depths_come_from_the_disparities_before_the_last_global_step(monkeypatch):
    calls = []
    real = slam.bundle_adjust
    monkeypatch.setattr(slam, "bundle_adjust", lambda poses, disps, *a, **k: (calls.append(disps.clone()),
                                                                               real(poses, disps, *a, **k))[1])
    options = slam.SlamOptions(area=64 * 96, warmup=4, backend_steps=(2,))
    images = _images(8, seed=1)
    no_person = torch.zeros(8, 8, 12, dtype=torch.bool)
    run, _ = slam.run_slam(constant_flow_net(3.0), images, no_person, K8, options, fill=False)
    assert run.count >= 4
    expected = convex_upsample(calls[-1], run.upmask)
    assert torch.allclose(run.upsampled_depths(), expected, atol=1e-6)
    assert not torch.allclose(convex_upsample(run.disps, run.upmask), expected, atol=1e-4)


# 9 ---------------------------------------------------------------------------------------------

def test_a_failed_cholesky_is_no_step_and_a_good_one_is_the_damped_solve():
    y = torch.ones(6, dtype=torch.float64)
    zero = torch.zeros(6, dtype=torch.float64)
    assert torch.equal(ba._damped_solve(-torch.eye(6, dtype=torch.float64), y, 1e-4, 0.1), zero)
    S = torch.diag(torch.arange(1.0, 7.0, dtype=torch.float64))
    expected = y / (torch.diagonal(S) * (1 + 1e-4) + 0.1)
    assert torch.allclose(ba._damped_solve(S, y, 1e-4, 0.1), expected, rtol=1e-12)


def test_disparities_are_clamped_once_after_all_iterations():
    poses, disps, K, targets, weights, eta, ii, jj = _tiny_ba(seed=2)
    disps = disps * 0 + 0.002
    targets = projective.reproject(poses, disps * 0 - 0.4, K, ii, jj)[0]     # wants negative disparity
    args = (K, targets, weights, eta, ii, jj, 1, 3, 1e-4, 0.1)
    p1, d1 = ba.gauss_newton_step(poses, disps, *args)
    assert (d1 < ba.MIN_DISP).any()
    p2, d2 = ba.gauss_newton_step(p1, d1, *args)
    q2, e2 = ba.gauss_newton_step(p1, d1.clamp(min=ba.MIN_DISP), *args)
    got_p, got_d = ba.bundle_adjust(poses, disps, K, targets, weights, eta, ii, jj, t0=1, t1=3, iters=2)
    assert torch.allclose(got_p, p2, atol=1e-12) and torch.allclose(got_d, d2.clamp(min=ba.MIN_DISP), atol=1e-12)
    assert (e2.clamp(min=ba.MIN_DISP) - got_d).abs().max() > 1e-4 or (q2 - got_p).abs().max() > 1e-6


# 10 --------------------------------------------------------------------------------------------

def test_precision_autocast_storage_and_the_keyframe_buffer():
    assert slam._amp_dtype("auto", torch.device("cuda")) == torch.float16       # TRAM on CUDA
    assert slam._amp_dtype("auto", torch.device("cpu")) is None
    with pytest.raises(ValueError, match="precision"):
        slam._amp_dtype("fp8", torch.device("cpu"))
    images, cells = _images(3), torch.zeros(3, 8, 12, dtype=torch.bool)
    s = slam.DroidSLAM(constant_flow_net(3.0), K8, slam.SlamOptions(precision="bf16", max_keyframes=2))
    with torch.no_grad():
        assert s.motion_filter(0, images[0], cells[0]) and s.motion_filter(1, images[1], cells[1])
        assert s.fmaps.dtype == s.hidden.dtype == s.inp.dtype == torch.bfloat16
        with pytest.raises(RuntimeError, match="at most 2 keyframes"):
            s.motion_filter(2, images[2], cells[2])
    assert slam.SlamOptions().max_keyframes == 512


@pytest.mark.skipif(not torch.cuda.is_available(), reason="CUDA is needed for TRAM's fp16 autocast")
def test_cuda_runs_under_fp16_with_half_storage():
    options = slam.SlamOptions(area=64 * 96, warmup=4, backend_steps=(1,), device="cuda")
    no_person = torch.zeros(8, 8, 12, dtype=torch.bool)
    run, poses = slam.run_slam(constant_flow_net(3.0).cuda(), _images(8), no_person, K8, options)
    assert run.fmaps.dtype == run.hidden.dtype == run.inp.dtype == torch.float16
    assert torch.isfinite(poses).all() and run.poses.dtype == torch.float32
