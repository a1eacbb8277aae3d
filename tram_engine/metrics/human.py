"""Human-motion accuracy, following TRAM's evaluation (eval_utils) plus WHAM's jitter and a
WHAM-style foot sliding.

Inputs are joints (N,J,3) in metres, N frames of one person, prediction and ground truth already
frame-aligned. Position errors come out in millimetres unless a docstring says otherwise.

Camera frame (per frame, after subtracting the pelvis = mean of joints `pelvis_idxs`, SMPL hips 1, 2):
  mpjpe, pa_mpjpe (plus a per-frame similarity Procrustes), pve, accel_error.
World frame: w_mpjpe / wa_mpjpe (100-frame chunks), rte, erve, jitter, foot_sliding.
Every metric returns the mean over frames; `per_frame=True` returns the per-frame values instead,
so that several sequences can be pooled frame by frame as TRAM does.
"""

from __future__ import annotations

import numpy as np

from ..geometry import umeyama

__all__ = [
    "SMPL_FOOT_JOINTS",
    "SMPL_FOOT_SIDES",
    "SMPL_PELVIS_JOINTS",
    "accel_error",
    "chunk_bounds",
    "contact_precision_recall",
    "erve",
    "foot_sliding",
    "human_metrics",
    "jitter",
    "mpjpe",
    "pa_mpjpe",
    "pelvis_align",
    "pve",
    "rte",
    "similarity_align",
    "w_mpjpe",
    "wa_mpjpe",
]

SMPL_PELVIS_JOINTS = (1, 2)          # left hip, right hip: TRAM's pelvis for camera-frame metrics
SMPL_FOOT_JOINTS = (7, 8, 10, 11)    # left ankle, right ankle, left toes, right toes
SMPL_FOOT_SIDES = (0, 1, 0, 1)       # column of a (N,2) left/right contact array for each foot joint
M2MM = 1000.0
JITTER_UNITS = {"m/s^3": 1.0, "10m/s^3": 10.0, "km/s^3": 1000.0}


# --- input checks ---------------------------------------------------------------------------------

def _points(name: str, x, min_frames: int = 1) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 3 or a.shape[2] != 3 or a.shape[1] < 1:
        raise ValueError(f"{name} must have shape (N,J,3), got {a.shape}")
    if a.shape[0] < min_frames:
        raise ValueError(f"{name} needs at least {min_frames} frames, got shape {a.shape}")
    return a


def _same_shape(name_a: str, a: np.ndarray, name_b: str, b: np.ndarray) -> None:
    if a.shape != b.shape:
        raise ValueError(f"{name_a} has shape {a.shape} but {name_b} has shape {b.shape}; they must match")


def _same_frames(name_a: str, a: np.ndarray, name_b: str, b: np.ndarray) -> None:
    if a.shape[0] != b.shape[0]:
        raise ValueError(f"{name_a} has shape {a.shape} but {name_b} has shape {b.shape}; "
                         "they must have the same number of frames")


def _pair(pred, gt, pred_name="pred_joints", gt_name="gt_joints", min_frames=1):
    p = _points(pred_name, pred, min_frames)
    g = _points(gt_name, gt, min_frames)
    _same_shape(pred_name, p, gt_name, g)
    return p, g


def _pelvis(joints: np.ndarray, pelvis_idxs) -> np.ndarray:
    idx = list(pelvis_idxs)
    if not idx or max(idx) >= joints.shape[1] or min(idx) < -joints.shape[1]:
        raise ValueError(f"pelvis_idxs {tuple(pelvis_idxs)} do not fit joints of shape {joints.shape}")
    return joints[:, idx].mean(axis=1, keepdims=True)


def _reduce(values: np.ndarray, per_frame: bool):
    return values if per_frame else float(np.mean(values))


def _point_error(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N,P,3) -> (N,) mean Euclidean distance over points."""
    return np.linalg.norm(a - b, axis=-1).mean(axis=-1)


# --- camera-frame metrics -------------------------------------------------------------------------

def pelvis_align(joints, pelvis_idxs=SMPL_PELVIS_JOINTS) -> np.ndarray:
    """Joints relative to the per-frame pelvis (mean of `pelvis_idxs`)."""
    j = _points("joints", joints)
    return j - _pelvis(j, pelvis_idxs)


def similarity_align(src, dst) -> np.ndarray:
    """Per frame, the least-squares similarity (scale, rotation, translation; Umeyama, no
    reflection) of src (N,P,3) onto dst (N,P,3), applied to src."""
    src, dst = _pair(src, dst, "src", "dst")
    mu_s = src.mean(axis=1, keepdims=True)
    mu_d = dst.mean(axis=1, keepdims=True)
    xs, xd = src - mu_s, dst - mu_d
    cov = np.einsum("npi,npj->nij", xd, xs) / src.shape[1]
    U, D, Vt = np.linalg.svd(cov)
    sign = np.where(np.linalg.det(U) * np.linalg.det(Vt) < 0, -1.0, 1.0)
    S = np.ones_like(D)
    S[:, -1] = sign
    R = (U * S[:, None, :]) @ Vt
    var = (xs * xs).sum(axis=(1, 2)) / src.shape[1]
    s = np.divide((D * S).sum(axis=1), var, out=np.ones_like(var), where=var > 0)
    return s[:, None, None] * np.einsum("nij,npj->npi", R, xs) + mu_d


def mpjpe(pred_joints, gt_joints, pelvis_idxs=SMPL_PELVIS_JOINTS, per_frame: bool = False):
    """MPJPE (mm): mean joint distance after subtracting each skeleton's own pelvis per frame."""
    p, g = _pair(pred_joints, gt_joints)
    return _reduce(M2MM * _point_error(p - _pelvis(p, pelvis_idxs), g - _pelvis(g, pelvis_idxs)), per_frame)


def pa_mpjpe(pred_joints, gt_joints, pelvis_idxs=SMPL_PELVIS_JOINTS, per_frame: bool = False):
    """PA-MPJPE (mm): MPJPE after a per-frame similarity Procrustes of pred onto gt."""
    p, g = _pair(pred_joints, gt_joints)
    p = p - _pelvis(p, pelvis_idxs)
    g = g - _pelvis(g, pelvis_idxs)
    return _reduce(M2MM * _point_error(similarity_align(p, g), g), per_frame)


def pve(pred_verts, gt_verts, pred_joints, gt_joints, pelvis_idxs=SMPL_PELVIS_JOINTS,
        per_frame: bool = False):
    """PVE (mm): mean vertex distance, each mesh moved by its own joints' pelvis (as MPJPE)."""
    pv, gv = _pair(pred_verts, gt_verts, "pred_verts", "gt_verts")
    pj, gj = _pair(pred_joints, gt_joints)
    _same_frames("pred_verts", pv, "pred_joints", pj)
    return _reduce(M2MM * _point_error(pv - _pelvis(pj, pelvis_idxs), gv - _pelvis(gj, pelvis_idxs)), per_frame)


def accel_error(pred_joints, gt_joints, fps: float = 30.0, pelvis_idxs=SMPL_PELVIS_JOINTS,
                drop_ends: bool = True, per_frame: bool = False):
    """Acceleration error in m/s^2 (TRAM's unit; joints in metres), camera frame.

    The second difference a[t] = x[t-1] - 2 x[t] + x[t+1] of the pelvis-aligned joints exists for
    t = 1..N-2; the per-frame error is the norm of a_pred - a_gt averaged over joints, times fps^2.
    drop_ends=True (TRAM: compute_error_accel(...)[1:-1]) also drops the first and last of those,
    so frames t = 2..N-3 are averaged; drop_ends=False keeps t = 1..N-2.
    """
    trim = 1 if drop_ends else 0
    p, g = _pair(pred_joints, gt_joints, min_frames=3 + 2 * trim)
    p = p - _pelvis(p, pelvis_idxs)
    g = g - _pelvis(g, pelvis_idxs)
    acc_p = p[:-2] - 2.0 * p[1:-1] + p[2:]
    acc_g = g[:-2] - 2.0 * g[1:-1] + g[2:]
    err = _point_error(acc_p, acc_g) * float(fps) ** 2
    return _reduce(err[trim:len(err) - trim], per_frame)


# --- world-frame metrics --------------------------------------------------------------------------

def chunk_bounds(num_frames: int, chunk: int = 100) -> list[tuple[int, int]]:
    """[start, end) chunks of `chunk` frames; when fewer than 2*chunk frames remain, the last chunk
    runs to the end (250 frames -> (0,100), (100,250); 199 -> (0,199)).

    TRAM's own loop differs at the edges (it ends the last chunk at N-1, and drops the tail when N
    is a multiple of the chunk); this function covers every frame exactly once.
    """
    if num_frames < 1 or chunk < 1:
        raise ValueError(f"chunk_bounds needs num_frames >= 1 and chunk >= 1, got {num_frames}, {chunk}")
    bounds, start = [], 0
    while start < num_frames:
        end = num_frames if num_frames - start < 2 * chunk else start + chunk
        bounds.append((start, end))
        start = end
    return bounds


def _chunked_world_error(pred, gt, chunk: int, fit_frames: int | None) -> np.ndarray:
    p, g = _pair(pred, gt, "pred_joints_world", "gt_joints_world")
    errors = []
    for a, b in chunk_bounds(len(p), chunk):
        fit_end = b if fit_frames is None else min(a + fit_frames, b)
        T = umeyama(p[a:fit_end].reshape(-1, 3), g[a:fit_end].reshape(-1, 3), with_scale=True)
        errors.append(_point_error(T.apply(p[a:b]), g[a:b]))
    return M2MM * np.concatenate(errors)


def w_mpjpe(pred_joints_world, gt_joints_world, chunk: int = 100, per_frame: bool = False):
    """W-MPJPE (mm, W-MPJPE100 for chunk=100): per chunk (see `chunk_bounds`), a similarity
    estimated from all joints of the chunk's first two frames maps pred onto gt for the whole
    chunk; the mean joint error is averaged over all frames of all chunks."""
    return _reduce(_chunked_world_error(pred_joints_world, gt_joints_world, chunk, 2), per_frame)


def wa_mpjpe(pred_joints_world, gt_joints_world, chunk: int = 100, per_frame: bool = False):
    """WA-MPJPE (mm): as `w_mpjpe`, with the similarity estimated from all joints of the chunk."""
    return _reduce(_chunked_world_error(pred_joints_world, gt_joints_world, chunk, None), per_frame)


def _root_positions(name: str, x, root_idx: int) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 3 and a.shape[2] == 3:
        return a[:, root_idx]
    if a.ndim == 2 and a.shape[1] == 3:
        return a
    raise ValueError(f"{name} must be joints (N,J,3) or root positions (N,3), got {a.shape}")


def rte(pred_world, gt_world, root_idx: int = 0, per_frame: bool = False):
    """Root translation error (%): the predicted root trajectory is rigidly aligned (Umeyama, no
    scale) onto the GT root over the whole sequence; per frame, the root distance divided by the
    GT root path length (sum of the frame-to-frame step lengths), x100. Inputs: joints (N,J,3),
    root = joint `root_idx`, or root positions (N,3). NaN when the GT root never moves."""
    p = _root_positions("pred_world", pred_world, root_idx)
    g = _root_positions("gt_world", gt_world, root_idx)
    _same_shape("pred_world root", p, "gt_world root", g)
    if len(p) < 2:
        raise ValueError(f"rte needs at least 2 frames, got {len(p)}")
    aligned = umeyama(p, g, with_scale=False).apply(p)
    path = float(np.linalg.norm(np.diff(g, axis=0), axis=1).sum())
    err = np.linalg.norm(aligned - g, axis=1)
    err = 100.0 * err / path if path > 0 else np.full_like(err, np.nan)
    return _reduce(err, per_frame)


def erve(pred_root_R, gt_root_R, pred_root_t, gt_root_t, root_idx: int = 0, per_frame: bool = False):
    """Egocentric root velocity error (mm/frame).

    For each step t -> t+1 (t = 0..N-2): v = root[t+1] - root[t]; the predicted step is rotated by
    R_align[t] = R_gt[t] @ R_pred[t]^T (i.e. both velocities are compared in their own root frame
    at t) and compared with the GT step; mean error norm x1000. Invariant to any global rotation or
    drifting heading of the prediction. Positions may be joints (N,J,3) (root = `root_idx`) or (N,3).
    """
    Rp = np.asarray(pred_root_R, dtype=np.float64)
    Rg = np.asarray(gt_root_R, dtype=np.float64)
    for name, R in (("pred_root_R", Rp), ("gt_root_R", Rg)):
        if R.ndim != 3 or R.shape[1:] != (3, 3):
            raise ValueError(f"{name} must have shape (N,3,3), got {R.shape}")
    _same_shape("pred_root_R", Rp, "gt_root_R", Rg)
    p = _root_positions("pred_root_t", pred_root_t, root_idx)
    g = _root_positions("gt_root_t", gt_root_t, root_idx)
    _same_shape("pred_root_t", p, "gt_root_t", g)
    _same_frames("pred_root_R", Rp, "pred_root_t", p)
    if len(p) < 2:
        raise ValueError(f"erve needs at least 2 frames, got {len(p)}")
    R_align = Rg[:-1] @ np.swapaxes(Rp[:-1], -1, -2)
    v_pred = np.einsum("nij,nj->ni", R_align, np.diff(p, axis=0))
    err = M2MM * np.linalg.norm(v_pred - np.diff(g, axis=0), axis=1)
    return _reduce(err, per_frame)


def jitter(joints_world, fps: float = 30.0, unit: str = "km/s^3", per_frame: bool = False):
    """Jitter (WHAM): norm of the third difference x[t+3] - 3x[t+2] + 3x[t+1] - x[t] (t = 0..N-4)
    times fps^3, averaged over joints and frames; joints in metres give m/s^3, then divided by
    the unit: 'km/s^3' (default, /1000), '10m/s^3' (/10, what WHAM's compute_jitter returns and
    its tables print) or 'm/s^3'. Use it on the prediction (and on GT for reference)."""
    if unit not in JITTER_UNITS:
        raise ValueError(f"unknown jitter unit {unit!r} (choose from {', '.join(JITTER_UNITS)})")
    j = _points("joints_world", joints_world, min_frames=4)
    jerk = j[3:] - 3.0 * j[2:-1] + 3.0 * j[1:-2] - j[:-3]
    per = np.linalg.norm(jerk, axis=-1).mean(axis=-1) * float(fps) ** 3 / JITTER_UNITS[unit]
    return _reduce(per, per_frame)


def foot_sliding(pred_joints_world, contacts=None, up_axis: int = 2, *, gt_joints_world=None,
                 foot_idxs=SMPL_FOOT_JOINTS, foot_sides=SMPL_FOOT_SIDES, height_threshold: float = 0.05,
                 per_step: bool = False):
    """Foot sliding (mm per frame): mean horizontal displacement of the predicted foot joints over
    the steps t -> t+1 where that foot joint is in contact at both t and t+1.

    Contact, per foot joint and frame:
      - `contacts` given: (N, len(foot_idxs)) per foot joint, or (N,2) left/right mapped onto
        the foot joints by `foot_sides` (ankle and toes of one foot share its flag); numbers are
        contact where > 0.5.
      - else from heights (GT joints when `gt_joints_world` is given, else the prediction): height
        along `up_axis` below that joint's own lowest height over the sequence + height_threshold
        (0.05 m). The per-joint floor makes ankles and toes comparable and needs no known floor;
        it assumes the floor is flat for the whole sequence.
    Horizontal = the two axes other than up_axis. Returns NaN when no contact step exists;
    per_step=True returns the displacement of every contact step (pooled over foot joints).
    """
    p = _points("pred_joints_world", pred_joints_world, min_frames=2)
    if up_axis not in (0, 1, 2):
        raise ValueError(f"up_axis must be 0, 1 or 2, got {up_axis!r}")
    feet = list(foot_idxs)
    if not feet or max(feet) >= p.shape[1]:
        raise ValueError(f"foot_idxs {tuple(foot_idxs)} do not fit pred_joints_world of shape {p.shape}")
    if contacts is not None:
        c = np.asarray(contacts)
        if c.dtype != bool:
            c = c.astype(np.float64) > 0.5
        if c.ndim == 2 and c.shape[0] == len(p) and c.shape[1] == len(feet):
            contact = c
        elif c.ndim == 2 and c.shape[0] == len(p) and c.shape[1] == 2 and len(foot_sides) == len(feet):
            contact = c[:, list(foot_sides)]
        else:
            raise ValueError(f"contacts has shape {c.shape} but pred_joints_world has shape {p.shape}; "
                             f"contacts must be (N,{len(feet)}) or (N,2)")
    else:
        ref = p
        if gt_joints_world is not None:
            ref = _points("gt_joints_world", gt_joints_world)
            _same_shape("pred_joints_world", p, "gt_joints_world", ref)
        h = ref[:, feet, up_axis]
        contact = h < h.min(axis=0, keepdims=True) + float(height_threshold)
    horizontal = [a for a in range(3) if a != up_axis]
    step = np.diff(p[:, feet][..., horizontal], axis=0)
    dist = M2MM * np.linalg.norm(step, axis=-1)
    both = contact[:-1] & contact[1:]
    values = dist[both]
    if per_step:
        return values
    return float(values.mean()) if values.size else float("nan")


def contact_precision_recall(pred_contacts, gt_contacts, threshold: float = 0.5) -> dict:
    """Foot-contact classification scores over all frames and feet: precision = TP/(TP+FP),
    recall = TP/(TP+FN), f1 = 2PR/(P+R); NaN where a denominator is 0. Non-boolean inputs are
    contact where > threshold. Also returns the counts tp, fp, fn for pooling sequences."""
    p = np.asarray(pred_contacts)
    g = np.asarray(gt_contacts)
    _same_shape("pred_contacts", p, "gt_contacts", g)
    p = p if p.dtype == bool else p.astype(np.float64) > threshold
    g = g if g.dtype == bool else g.astype(np.float64) > threshold
    tp = int(np.sum(p & g))
    fp = int(np.sum(p & ~g))
    fn = int(np.sum(~p & g))
    precision = tp / (tp + fp) if tp + fp else float("nan")
    recall = tp / (tp + fn) if tp + fn else float("nan")
    if np.isnan(precision) or np.isnan(recall):
        f1 = float("nan")
    else:
        f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
    return {"precision": float(precision), "recall": float(recall), "f1": float(f1), "tp": tp, "fp": fp, "fn": fn}


# --- everything at once ---------------------------------------------------------------------------

def human_metrics(pred_joints_cam=None, gt_joints_cam=None, pred_joints_world=None, gt_joints_world=None, *,
                  pred_verts_cam=None, gt_verts_cam=None, pred_root_R=None, gt_root_R=None,
                  pred_contacts=None, gt_contacts=None, fps: float = 30.0,
                  pelvis_idxs=SMPL_PELVIS_JOINTS, root_idx: int = 0, foot_idxs=SMPL_FOOT_JOINTS,
                  up_axis: int = 2, chunk: int = 100, height_threshold: float = 0.05,
                  jitter_unit: str = "km/s^3") -> dict:
    """The metrics that the given inputs allow, in one dict.

    camera joints -> mpjpe, pa_mpjpe, accel (m/s^2), and pve when both vertex arrays are given;
    world joints -> w_mpjpe{chunk}, wa_mpjpe{chunk}, rte_pct, jitter (prediction, `jitter_unit`),
    foot_sliding_mm (contacts: gt_contacts if given, else GT foot heights); with root orientations
    (world, (N,3,3)) also erve (mm/frame); with both contact arrays contact_precision/recall/f1.
    num_frames is always there.
    """
    out: dict = {}
    if (pred_joints_cam is None) != (gt_joints_cam is None):
        raise ValueError("give both pred_joints_cam and gt_joints_cam, or neither")
    if (pred_joints_world is None) != (gt_joints_world is None):
        raise ValueError("give both pred_joints_world and gt_joints_world, or neither")
    if pred_joints_cam is None and pred_joints_world is None:
        raise ValueError("human_metrics needs camera-frame or world-frame joints")
    if pred_joints_cam is not None:
        pc, gc = _pair(pred_joints_cam, gt_joints_cam, "pred_joints_cam", "gt_joints_cam")
        out["num_frames"] = len(pc)
        out["mpjpe"] = mpjpe(pc, gc, pelvis_idxs)
        out["pa_mpjpe"] = pa_mpjpe(pc, gc, pelvis_idxs)
        if pred_verts_cam is not None and gt_verts_cam is not None:
            out["pve"] = pve(pred_verts_cam, gt_verts_cam, pc, gc, pelvis_idxs)
        if len(pc) >= 5:
            out["accel"] = accel_error(pc, gc, fps, pelvis_idxs)
    if pred_joints_world is not None:
        pw, gw = _pair(pred_joints_world, gt_joints_world, "pred_joints_world", "gt_joints_world")
        if "num_frames" in out and out["num_frames"] != len(pw):
            raise ValueError(f"pred_joints_cam has {out['num_frames']} frames but pred_joints_world has "
                             f"shape {pw.shape}; they must have the same number of frames")
        out["num_frames"] = len(pw)
        out[f"w_mpjpe{chunk}"] = w_mpjpe(pw, gw, chunk)
        out[f"wa_mpjpe{chunk}"] = wa_mpjpe(pw, gw, chunk)
        if len(pw) >= 2:
            out["rte_pct"] = rte(pw, gw, root_idx)
            out["foot_sliding_mm"] = foot_sliding(pw, gt_contacts, up_axis, gt_joints_world=gw,
                                                  foot_idxs=foot_idxs, height_threshold=height_threshold)
            if pred_root_R is not None and gt_root_R is not None:
                out["erve"] = erve(pred_root_R, gt_root_R, pw, gw, root_idx)
        if len(pw) >= 4:
            out["jitter"] = jitter(pw, fps, jitter_unit)
    if pred_contacts is not None and gt_contacts is not None:
        scores = contact_precision_recall(pred_contacts, gt_contacts)
        out.update({f"contact_{k}": scores[k] for k in ("precision", "recall", "f1")})
    return out
