"""Dense BA alone (no network) on the tiny rendered walk-along scene (48 frames, 320x180, cached).

The five depth keyframes (0, 10, ..., 40) become BA keyframes at 1/8 resolution (40x22 cells,
intrinsics / 8). Flow targets for all 20 ordered pairs come from the rendered depth and the true
poses. Keyframes 0 and 1 are held at the truth (t0 = 2, which also fixes the monocular scale);
the others start 1-2 degrees and a few cm off, and every inverse depth starts at the median.

"Moving person": the rendered person covers about 4 % of the frame, less than the 30 % the
acceptance asks for, so each source keyframe's person region is the rendered person's cells plus
a full-height band of columns centred on the person, widened until 30 % of the cells are in it.
Its target flow is what those points would show if they walked 0.15 m per 10 frames along the
world x axis: a consistent but wrong motion. Masking zeroes the weights on the source keyframe's
person cells, as TRAM does before every BA.
"""

from __future__ import annotations

import importlib.util
import os

import numpy as np
import pytest
import torch
from conftest import shared_data

from tram_engine.camera.droid import ba, lie, projective

D = torch.float64
H8, W8 = 22, 40
PERSON_FRACTION = 0.30
PERSON_SPEED = np.array([0.015, 0.0, 0.0])   # metres per frame, world axes


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def scene():
    shared_data("human_motion", "amass_sample_human_body_prior", "amass_sample.npz")
    if not os.environ.get("TRAM_BLENDER_PYTHON") and importlib.util.find_spec("bpy") is None:
        pytest.skip("no renderer: the PyPI bpy module (or $TRAM_BLENDER_PYTHON) is needed")
    from tram_engine.synth import SynthSettings, load_ground_truth, synthesize

    gt = load_ground_truth(synthesize(SynthSettings(seed=0, frames=48, width=320, height=180)))
    kf = gt.keyframes
    R_cw = torch.tensor(gt.cam_R[kf], dtype=D).transpose(1, 2)
    C = torch.tensor(gt.cam_T[kf], dtype=D)
    G_world = lie.from_Rt(R_cw, -(R_cw @ C[..., None])[..., 0])
    # DROID's world is the first keyframe's camera
    G = lie.compose(G_world, lie.inverse(G_world[:1]).expand_as(G_world))
    depth = torch.tensor(gt.depth[:, ::8, ::8][:, :H8, :W8], dtype=D)
    assert (depth > 0).all()
    K = (torch.tensor(gt.intrinsics, dtype=D) / 8).repeat(len(kf), 1)
    person = torch.zeros(len(kf), H8, W8, dtype=torch.bool)
    for n, f in enumerate(kf):
        cells = torch.tensor(gt.masks[f, ::8, ::8][:H8, :W8] > 0)
        cols = torch.nonzero(cells.any(0)).squeeze(1).double()
        centre = int(cols.mean()) if len(cols) else W8 // 2
        half = 0
        while True:
            band = torch.zeros_like(cells)
            band[:, max(0, centre - half):centre + half + 1] = True
            if (band | cells).double().mean() >= PERSON_FRACTION:
                break
            half += 1
        person[n] = band | cells
    N = len(kf)
    ii, jj = torch.meshgrid(torch.arange(N), torch.arange(N), indexing="ij")
    keep = ii != jj
    ii, jj = ii[keep], jj[keep]
    target, valid = projective.reproject(G, 1.0 / depth, K, ii, jj)
    assert valid.all()
    # the person's points, moved in the world between frame ii and frame jj, seen from jj
    P_i = projective.unproject(1.0 / depth[ii], K[ii])[..., :3] / (1.0 / depth[ii])[..., None]
    X_w = lie.act(lie.inverse(G[ii])[:, None, None], P_i)
    shift = torch.tensor(PERSON_SPEED, dtype=D) * torch.tensor(kf[jj] - kf[ii], dtype=D)[:, None]
    X_moved = X_w + shift[:, None, None]
    P_j = lie.act(G[jj][:, None, None], X_moved)
    moving = projective.project(torch.cat([P_j, torch.ones_like(P_j[..., :1])], -1), K[jj])
    wrong = torch.where(person[ii][..., None], moving, target)
    centres = lie.inverse(G)[:, :3]
    path = float((centres[1:] - centres[:-1]).norm(dim=-1).sum())
    return dict(G=G, depth=depth, K=K, ii=ii, jj=jj, target=target, wrong=wrong, person=person, path=path,
                frames=kf)


def _start(s, seed=0):
    gen = torch.Generator().manual_seed(seed)
    G0 = s["G"].clone()
    xi = torch.cat([0.03 * torch.randn(len(G0), 3, generator=gen, dtype=D),
                    0.025 * torch.randn(len(G0), 3, generator=gen, dtype=D)], -1)
    G0[2:] = lie.retract(G0[2:], xi[2:])
    disps = torch.full_like(s["depth"], float((1.0 / s["depth"]).median()))
    return G0, disps


def _solve(s, target, weights, steps=15, dtype=D):
    poses, disps = _start(s)
    eta = torch.full_like(disps, 0.01)
    for _ in range(steps):
        poses, disps = ba.bundle_adjust(poses.to(dtype), disps.to(dtype), s["K"].to(dtype), target.to(dtype),
                                        weights.to(dtype), eta.to(dtype), s["ii"], s["jj"], t0=2, iters=2,
                                        lm=1e-4, ep=0.1)
    return poses.double(), disps.double()


def _errors(s, poses):
    rel = lie.compose(poses, lie.inverse(s["G"]))
    rot_deg = float(lie.so3_log(rel[:, 3:]).norm(dim=-1).max()) * 180 / np.pi
    err = lie.inverse(poses)[:, :3] - lie.inverse(s["G"])[:, :3]
    ate = float(err.norm(dim=-1).pow(2).mean().sqrt())
    return rot_deg, ate


def _noisy(target, sigma=0.05, seed=1):
    gen = torch.Generator().manual_seed(seed)
    return target + sigma * torch.randn(target.shape, generator=gen, dtype=D)


def test_ba_converges_to_true_poses_and_depths_from_a_perturbed_start(scene):
    start_rot, start_ate = _errors(scene, _start(scene)[0])
    assert start_rot > 1.0 and start_ate > 0.02           # the start is really off
    w = torch.ones_like(scene["target"])
    poses, disps = _solve(scene, scene["target"], w)
    rot, ate = _errors(scene, poses)
    assert rot < 0.05 and ate < 1e-3 * scene["path"], (rot, ate, scene["path"])
    assert float((1.0 / disps - scene["depth"]).abs().max()) < 1e-3
    # float32 (the dtype the network runs in) reaches the same accuracy
    rot32, ate32 = _errors(scene, _solve(scene, scene["target"], w, dtype=torch.float32)[0])
    assert rot32 < 0.05 and ate32 < 1e-3 * scene["path"], (rot32, ate32)


def test_person_region_is_thirty_percent_and_its_flow_is_wrong(scene):
    frac = scene["person"].double().mean(dim=(1, 2))
    assert ((frac >= PERSON_FRACTION) & (frac < PERSON_FRACTION + 0.06)).all(), frac
    gap = (scene["wrong"] - scene["target"]).norm(dim=-1)
    on = scene["person"][scene["ii"]]
    assert float(gap[~on].max()) == 0.0 and float(gap[on].mean()) > 1.0


def test_masking_the_person_keeps_ba_accurate_and_not_masking_does_not(scene):
    """Exact background flow: masked BA meets the clean acceptance bounds; unmasked misses them by
    5x. With 0.05 px noise on every target the clean error is a real number, and the masked run
    stays within 2x of it while the unmasked one is at least 5x worse."""
    w = torch.ones_like(scene["target"])
    masked_w = torch.where(scene["person"][scene["ii"]][..., None], 0.0, w)
    rot_m, ate_m = _errors(scene, _solve(scene, scene["wrong"], masked_w)[0])
    rot_u, ate_u = _errors(scene, _solve(scene, scene["wrong"], w)[0])
    bound = 1e-3 * scene["path"]
    assert rot_m < 0.05 and ate_m < bound, (rot_m, ate_m)
    assert ate_u > 5 * bound, (ate_u, bound)

    rot_c, ate_c = _errors(scene, _solve(scene, _noisy(scene["target"]), w)[0])
    rot_m, ate_m = _errors(scene, _solve(scene, _noisy(scene["wrong"]), masked_w)[0])
    rot_u, ate_u = _errors(scene, _solve(scene, _noisy(scene["wrong"]), w)[0])
    assert ate_m <= 2 * ate_c and rot_m <= 2 * rot_c, (ate_c, ate_m, rot_c, rot_m)
    assert ate_u >= 5 * ate_c and rot_u >= 5 * rot_c, (ate_c, ate_u, rot_c, rot_u)


def test_fixed_poses_stay_and_motion_only_keeps_depths(scene):
    poses, disps = _start(scene)
    w = torch.ones_like(scene["target"])
    out_p, out_d = ba.bundle_adjust(poses, disps, scene["K"], scene["target"], w, None, scene["ii"], scene["jj"],
                                    t0=2, iters=3, motion_only=True)
    assert torch.equal(out_p[:2], poses[:2]) and torch.equal(out_d, disps)
    assert not torch.allclose(out_p[2:], poses[2:])
    # disparities never go below the clamp, even from a start far beyond the scene
    far = torch.full_like(disps, 1e-4)
    _, d = ba.bundle_adjust(scene["G"], far, scene["K"], scene["target"], w, None, scene["ii"], scene["jj"], t0=2,
                            iters=1)
    assert float(d.min()) >= ba.MIN_DISP
