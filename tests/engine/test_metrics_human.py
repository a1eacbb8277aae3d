import numpy as np
import pytest
from helpers.synthetic import random_rotations

from tram_engine.geometry import rz
from tram_engine.metrics.human import (
    accel_error,
    chunk_bounds,
    contact_precision_recall,
    erve,
    foot_sliding,
    human_metrics,
    jitter,
    mpjpe,
    pa_mpjpe,
    pelvis_align,
    pve,
    rte,
    similarity_align,
    w_mpjpe,
    wa_mpjpe,
)


def _motion(rng, n=30, j=24):
    """A walking body: fixed random skeleton, small per-frame pose noise, a random-walk root."""
    skeleton = rng.normal(scale=0.3, size=(j, 3))
    root = np.cumsum(rng.normal(scale=0.02, size=(n, 3)), axis=0)
    return skeleton[None] + root[:, None] + rng.normal(scale=0.01, size=(n, j, 3))


def _similarity(rng, x, s=None):
    s = rng.uniform(0.5, 2.0) if s is None else s
    return s * x @ random_rotations(rng, ()).T + rng.normal(size=3)


# A 4-joint body whose pelvis (mean of joints 1 and 2) is at the origin.
CROSS = np.array([[0.0, 0, 1], [-1, 0, 0], [1, 0, 0], [0, 0, -1]])


def test_identical_inputs_give_zero(rng):
    gt = _motion(rng, n=40)
    R = random_rotations(rng, (40,))
    verts = _motion(rng, n=40, j=50)
    contacts = rng.uniform(size=(40, 2)) > 0.5
    out = human_metrics(gt, gt, gt, gt, pred_verts_cam=verts, gt_verts_cam=verts, pred_root_R=R, gt_root_R=R,
                        pred_contacts=contacts, gt_contacts=contacts)
    for key in ("mpjpe", "pa_mpjpe", "pve", "accel", "w_mpjpe100", "wa_mpjpe100", "rte_pct", "erve"):
        assert out[key] == pytest.approx(0, abs=1e-6), key
    assert out["contact_precision"] == out["contact_recall"] == out["contact_f1"] == 1.0
    assert out["num_frames"] == 40 and out["jitter"] > 0 and out["foot_sliding_mm"] > 0


def test_mpjpe_of_a_similarity_copy_is_analytic_and_pa_mpjpe_zero():
    # pred = 2 Rz(180) gt + t: after pelvis subtraction joints 0 and 3 go from +-z to +-2z (1 m off),
    # joints 1 and 2 from -+x to +-2x (3 m off): mean 2 m.
    gt = np.stack([CROSS + [0.0, 0, 0], CROSS + [5.0, 1, 0], CROSS + [0, -2, 3]])
    pred = 2.0 * gt @ rz(np.pi).T + [[[1.0, 2, 3]], [[0, 0, 0]], [[-4, 0, 1]]]
    assert mpjpe(pred, gt) == pytest.approx(2000.0)
    assert mpjpe(pred, gt, per_frame=True) == pytest.approx([2000.0] * 3)
    assert pa_mpjpe(pred, gt) == pytest.approx(0, abs=1e-9)
    assert pelvis_align(gt) == pytest.approx(np.stack([CROSS] * 3))


def test_pa_mpjpe_fits_each_frame_separately(rng):
    gt = _motion(rng, n=12)
    pred = np.stack([_similarity(rng, frame) for frame in gt])
    assert pa_mpjpe(pred, gt) == pytest.approx(0, abs=1e-9)
    assert mpjpe(pred, gt) > 10.0
    aligned = similarity_align(pred, gt)
    assert np.allclose(aligned, gt, atol=1e-12)


def test_pa_mpjpe_does_not_undo_a_mirror(rng):
    gt = _motion(rng, n=3)
    mirrored = gt * [-1.0, 1.0, 1.0]
    assert pa_mpjpe(mirrored, gt) > 10.0


def test_pve_uses_the_joint_pelvis(rng):
    joints = _motion(rng, n=5)
    verts = _motion(rng, n=5, j=60)
    shift = np.array([0.3, 0.0, 0.4])
    assert pve(verts + shift, verts, joints + shift, joints) == pytest.approx(0, abs=1e-9)
    # The mesh moved but its joints did not: the whole 0.5 m offset remains.
    assert pve(verts + shift, verts, joints, joints) == pytest.approx(500.0)


def _constant_acceleration(n=20, j=6):
    t = np.arange(n, dtype=np.float64)[:, None, None]
    x0 = np.linspace(0, 1, 3 * j).reshape(1, j, 3)
    return x0 + 0.01 * t * np.array([1.0, 0, 0]) + 0.5 * 0.002 * t ** 2 * np.array([0, 0, 1.0])


def test_accel_error_of_a_single_bump():
    # N = 20, J = 6, fps = 30. A bump d (|d| = 5 mm) on joint 5 at frame k changes the second
    # difference by +d, -2d, +d at t = k-1, k, k+1: per-frame errors |d|/6, 2|d|/6, |d|/6.
    gt = _constant_acceleration()
    d = np.array([0.003, 0.004, 0.0])
    pred = gt.copy()
    pred[10, 5] += d
    # drop_ends (TRAM): t = 2..17 -> 16 frames; (4 |d| / 6) / 16 * 30^2 = 0.1875 m/s^2.
    assert accel_error(pred, gt) == pytest.approx(4 * 0.005 / 6 / 16 * 900)
    assert accel_error(pred, gt) == pytest.approx(0.1875)
    # All of t = 1..18 -> 18 frames.
    assert accel_error(pred, gt, drop_ends=False) == pytest.approx(4 * 0.005 / 6 / 18 * 900)
    assert len(accel_error(pred, gt, per_frame=True)) == 16
    # Bump at frame 1: errors at t = 1 (2|d|/6, dropped by TRAM) and t = 2 (|d|/6).
    early = gt.copy()
    early[1, 5] += d
    assert accel_error(early, gt) == pytest.approx(0.005 / 6 / 16 * 900)
    assert accel_error(early, gt, drop_ends=False) == pytest.approx(3 * 0.005 / 6 / 18 * 900)
    assert accel_error(early, gt, fps=60.0) == pytest.approx(4 * accel_error(early, gt))


def test_accel_error_is_measured_after_pelvis_alignment(rng):
    gt = _constant_acceleration()
    shaken = gt + rng.normal(scale=0.05, size=(len(gt), 1, 3))  # every joint moves with the pelvis
    assert accel_error(shaken, gt) == pytest.approx(0, abs=1e-9)


def test_chunk_bounds():
    assert chunk_bounds(250) == [(0, 100), (100, 250)]
    assert chunk_bounds(300) == [(0, 100), (100, 200), (200, 300)]
    assert chunk_bounds(200) == [(0, 100), (100, 200)]
    assert chunk_bounds(199) == [(0, 199)]
    assert chunk_bounds(40) == [(0, 40)]
    assert chunk_bounds(25, chunk=10) == [(0, 10), (10, 25)]


def test_w_mpjpe_aligns_each_chunk_on_its_first_two_frames(rng):
    # 250 frames -> chunks [0,100) and [100,250). pred = T(gt), plus d (|d| = 0.5 m) on frames
    # 102..249. Chunk 2 is aligned on frames 100, 101, which T alone explains, so frames 102..249
    # keep the full 0.5 m: W-MPJPE = 148 * 500 mm / 250 frames = 296 mm. Other chunks, or a fit
    # on more frames, would give something else.
    gt = _motion(rng, n=250)
    moved = gt.copy()
    moved[102:] += [0.3, 0.0, 0.4]
    pred = _similarity(rng, moved, s=1.7)
    assert w_mpjpe(pred, gt) == pytest.approx(296.0)
    per = w_mpjpe(pred, gt, per_frame=True)
    assert per.shape == (250,)
    assert per[:102] == pytest.approx(np.zeros(102), abs=1e-6) and per[102:] == pytest.approx(np.full(148, 500.0))
    # WA fits all 150 frames of chunk 2, so it follows the 148 shifted ones: far below W.
    assert 1.0 < wa_mpjpe(pred, gt) < 50.0


def test_wa_mpjpe_one_similarity_per_chunk(rng):
    gt = _motion(rng, n=250)
    gt[100] = gt[100].mean(axis=0)  # all joints in one point: frame 100 alone cannot fix rotation or scale
    pred = np.concatenate([_similarity(rng, gt[:100]), _similarity(rng, gt[100:])])
    assert wa_mpjpe(pred, gt) == pytest.approx(0, abs=1e-6)
    assert w_mpjpe(pred, gt) == pytest.approx(0, abs=1e-6)
    # A third transform from frame 200 on lies inside the chunk [100,250): WA can no longer be 0.
    split = pred.copy()
    split[200:] = _similarity(rng, gt[200:])
    assert wa_mpjpe(split, gt) > 1.0


def test_rte_of_a_scaled_trajectory():
    # GT root on the unit square corners (path length 3), pred = 2 G gt + c. A rigid fit maps the
    # prediction's centroid onto the GT centroid mu and removes G, leaving 2 (g - mu) against
    # (g - mu): each frame is |g - mu| = sqrt(0.5) off. RTE = 100 * sqrt(0.5) / 3 = 23.57 %.
    # (In general |1 - s| * mean |g_t - mu| / path * 100.)
    gt = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    G = random_rotations(np.random.default_rng(0), ())
    pred = 2.0 * gt @ G.T + [4.0, 5.0, 6.0]
    expected = 100 * np.sqrt(0.5) / 3
    assert rte(pred, gt) == pytest.approx(expected)
    # Same through joints: root = joint 0.
    body = np.zeros((4, 3, 3))
    assert rte(pred[:, None] + body, gt[:, None] + body) == pytest.approx(expected)
    assert rte(gt @ G.T + 1.0, gt) == pytest.approx(0, abs=1e-9)


def test_erve(rng):
    n = 30
    gt_R = random_rotations(rng, (n,))
    gt_p = np.cumsum(rng.normal(scale=0.02, size=(n, 3)), axis=0)
    G = random_rotations(rng, ())
    assert erve(G @ gt_R, gt_R, gt_p @ G.T + [1.0, 2, 3], gt_p) == pytest.approx(0, abs=1e-9)
    # A heading that drifts every frame is also invisible: each step is seen in its own root frame.
    drift = np.stack([rz(0.1 * i) for i in range(n)])
    steps = np.einsum("nij,nj->ni", drift[:-1], np.diff(gt_p, axis=0))
    drifted = np.concatenate([gt_p[:1], gt_p[:1] + np.cumsum(steps, axis=0)])
    assert erve(drift @ gt_R, gt_R, drifted, gt_p) == pytest.approx(0, abs=1e-9)
    # Straight walk at 10 mm/frame predicted at twice the speed: 10 mm/frame error.
    line = np.arange(n)[:, None] * np.array([0.01, 0.0, 0.0])
    assert erve(gt_R, gt_R, 2 * line, line) == pytest.approx(10.0)
    assert erve(gt_R, gt_R, 2 * line, line, per_frame=True).shape == (n - 1,)


def test_jitter_of_a_cubic_path():
    # x_t = c t^3 (t in frames): third difference 6c per frame^3 -> 6c fps^3 m/s^3 for every joint.
    # c = 1 mm, fps = 30: 6e-3 * 27000 = 162 m/s^3 = 0.162 km/s^3.
    t = np.arange(12, dtype=np.float64)[:, None, None]
    joints = np.arange(9.0).reshape(1, 3, 3) + 0.001 * t ** 3 * np.array([1.0, 0, 0])
    assert jitter(joints) == pytest.approx(0.162)
    assert jitter(joints, unit="m/s^3") == pytest.approx(162.0)
    assert jitter(joints, unit="10m/s^3") == pytest.approx(16.2)
    assert jitter(joints, fps=60.0) == pytest.approx(8 * 0.162)
    assert jitter(joints, per_frame=True).shape == (9,)
    quadratic = np.arange(9.0).reshape(1, 3, 3) + 0.001 * t ** 2
    assert jitter(quadratic) == pytest.approx(0, abs=1e-9)


def _dragged_feet(n=10, up_axis=2):
    """Left ankle (7) and toes (10) dragged 20 mm/frame along x and bobbing 10 mm in height on frames
    2..6; outside that the feet swing 0.5 m/frame. Everything else still."""
    joints = np.zeros((n, 24, 3))
    x = np.concatenate([[0.0, 0.5], 1.0 + 0.02 * np.arange(5), 1.08 + 0.5 * np.arange(1, 4)])
    height = np.where((np.arange(n) >= 2) & (np.arange(n) <= 6), 0.02 + 0.01 * (np.arange(n) % 2), 0.3)
    horizontal = next(a for a in range(3) if a != up_axis)
    for j, above_toes in ((7, 0.08), (10, 0.0)):  # the ankle sits 8 cm above the toes
        joints[:, j, horizontal] = x
        joints[:, j, up_axis] = height + above_toes
    contacts = np.zeros((n, 2), bool)
    contacts[2:7, 0] = True
    return joints, contacts


def test_foot_sliding_with_contact_flags():
    joints, contacts = _dragged_feet()
    # Contact steps (2,3)..(5,6) for both left joints, each 20 mm horizontally.
    assert foot_sliding(joints, contacts) == pytest.approx(20.0)
    assert foot_sliding(joints, contacts, per_step=True) == pytest.approx(np.full(8, 20.0))
    per_joint = np.zeros((10, 4), bool)
    per_joint[2:7, 0] = True  # ankle only
    assert foot_sliding(joints, per_joint) == pytest.approx(20.0)
    assert np.isnan(foot_sliding(joints, np.zeros((10, 2), bool)))


def test_foot_sliding_from_heights():
    joints, _ = _dragged_feet()
    left = (7, 10)
    # GT heights: each left foot joint is within 5 cm of its own lowest point exactly on frames 2..6.
    assert foot_sliding(joints, None, gt_joints_world=joints, foot_idxs=left) == pytest.approx(20.0)
    assert foot_sliding(joints, None, gt_joints_world=joints, foot_idxs=left, per_step=True).size == 8
    y_up, _ = _dragged_feet(up_axis=1)
    assert foot_sliding(y_up, None, up_axis=1, foot_idxs=left) == pytest.approx(20.0)
    # The still right foot (8, 11) is at its own lowest point, so in contact on all 9 steps, at 0 mm.
    assert foot_sliding(joints, None, gt_joints_world=joints) == pytest.approx(8 * 20.0 / (8 + 2 * 9))
    # Heights come from the GT when given: a GT foot always high in the air except frame 0 -> no step.
    lifted = joints.copy()
    lifted[1:, :, 2] += 1.0
    assert np.isnan(foot_sliding(joints, None, gt_joints_world=lifted))


def test_contact_precision_recall():
    out = contact_precision_recall(np.array([1, 1, 0, 0, 1], bool), np.array([1, 0, 1, 0, 1], bool))
    assert (out["tp"], out["fp"], out["fn"]) == (2, 1, 1)
    assert out["precision"] == pytest.approx(2 / 3) and out["recall"] == pytest.approx(2 / 3)
    assert out["f1"] == pytest.approx(2 / 3)
    out = contact_precision_recall(np.array([[0.9, 0.8], [0.7, 0.6]]), np.array([[1, 0], [0, 0]]))
    assert out["precision"] == pytest.approx(0.25) and out["recall"] == 1.0 and out["f1"] == pytest.approx(0.4)
    assert np.isnan(contact_precision_recall(np.zeros(3, bool), np.zeros(3, bool))["precision"])


def test_human_metrics_matches_the_parts(rng):
    gt_c, gt_w = _motion(rng, n=20), _motion(rng, n=20)
    pred_c = gt_c + rng.normal(scale=0.02, size=gt_c.shape)
    pred_w = gt_w + rng.normal(scale=0.02, size=gt_w.shape)
    out = human_metrics(pred_c, gt_c, pred_w, gt_w)
    assert set(out) == {"num_frames", "mpjpe", "pa_mpjpe", "accel", "w_mpjpe100", "wa_mpjpe100", "rte_pct",
                        "foot_sliding_mm", "jitter"}
    assert out["mpjpe"] == mpjpe(pred_c, gt_c) and out["pa_mpjpe"] == pa_mpjpe(pred_c, gt_c)
    assert out["accel"] == accel_error(pred_c, gt_c) and out["rte_pct"] == rte(pred_w, gt_w)
    assert out["w_mpjpe100"] == w_mpjpe(pred_w, gt_w) and out["wa_mpjpe100"] == wa_mpjpe(pred_w, gt_w)
    assert out["jitter"] == jitter(pred_w)
    assert out["foot_sliding_mm"] == foot_sliding(pred_w, None, gt_joints_world=gt_w)
    assert set(human_metrics(pred_c, gt_c)) == {"num_frames", "mpjpe", "pa_mpjpe", "accel"}


def test_shape_errors_name_the_arguments():
    a, b = np.zeros((5, 24, 3)), np.zeros((6, 24, 3))
    with pytest.raises(ValueError, match=r"pred_joints has shape \(5, 24, 3\) but gt_joints has shape \(6, 24, 3\)"):
        mpjpe(a, b)
    with pytest.raises(ValueError, match=r"pred_joints_world has shape \(5, 24, 3\) but gt_joints_world"):
        w_mpjpe(a, b)
    with pytest.raises(ValueError, match=r"pred_verts must have shape \(N,J,3\)"):
        pve(np.zeros((5, 10)), np.zeros((5, 10)), a, a)
    with pytest.raises(ValueError, match=r"contacts has shape \(5, 3\)"):
        foot_sliding(a, np.zeros((5, 3), bool))
    with pytest.raises(ValueError, match=r"pred_root_R has shape \(4, 3, 3\) but pred_root_t has shape \(5, 3\)"):
        erve(np.tile(np.eye(3), (4, 1, 1)), np.tile(np.eye(3), (4, 1, 1)), a[:, 0], a[:, 0])
    with pytest.raises(ValueError, match="at least 5 frames"):
        accel_error(a[:4], a[:4])
    with pytest.raises(ValueError, match="unknown jitter unit"):
        jitter(a, unit="mm")
