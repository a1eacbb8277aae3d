"""Builders for test data: random results, synthetic SMPL model files, official TRAM folders."""

from __future__ import annotations

import pickle
import sys
import types
from pathlib import Path

import numpy as np

from tram_engine.contract import CameraTrack, PersonTrack, Result, Source
from tram_engine.geometry import axis_angle_to_matrix
from tram_engine.skeleton import SMPL_PARENTS, forward_kinematics, template_rest_joints


def random_rotations(rng, shape, max_angle=np.pi):
    axis = rng.normal(size=shape + (3,))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = rng.uniform(0, max_angle, size=shape + (1,))
    return axis_angle_to_matrix(axis * angle)


def random_camera_path(rng, n):
    """A smooth camera path with OpenCV axes looking roughly along +Y of a Z-up world."""
    t = np.linspace(0, 1, n)
    C = np.stack([2 * np.sin(2 * t), -4 + 3 * t, 1.5 + 0.1 * np.cos(5 * t)], axis=1)
    base = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])  # camera z -> world +Y, camera y -> world -Z
    wobble = random_rotations(rng, (n,), max_angle=0.15)
    return base[None] @ wobble, C


def random_result(rng, num_frames=30, num_people=2, start=5) -> Result:
    R, C = random_camera_path(rng, num_frames)
    people = []
    for k in range(num_people):
        m = num_frames - 3 * k
        frames = np.arange(start + k, start + k + m)
        rot = random_rotations(rng, (m, 24), max_angle=0.6)
        rot[:, 0] = random_rotations(rng, (m,), max_angle=np.pi)
        rest = template_rest_joints(1.6 + 0.1 * k)
        transl_w = rng.normal(size=(m, 3))
        joints_w, _ = forward_kinematics(rest, rot, transl_w)
        cam_R, cam_C = R[frames - start], C[frames - start]
        joints_c = np.einsum("mji,mkj->mki", cam_R, joints_w - cam_C[:, None])
        go_cam = np.swapaxes(cam_R, -1, -2) @ rot[:, 0]
        J0 = rest[0]
        transl_c = np.einsum("mji,mj->mi", cam_R, J0 + transl_w - cam_C) - J0
        people.append(PersonTrack(
            track_id=10 + k, frames=frames, global_orient_world=rot[:, 0], global_orient_cam=go_cam,
            body_pose=rot[:, 1:], betas=rng.normal(size=(m, 10)), transl_world=transl_w, transl_cam=transl_c,
            joints_world=joints_w, joints_cam=joints_c, confidence=rng.uniform(size=m),
            contacts=rng.uniform(size=(m, 2)) > 0.5, rest_joints=rest, body_model="smpl", name=f"p{k}"))
    return Result(
        source=Source(video="/videos/take.mp4", fps=29.97, width=1280, height=720, frame_count=start + num_frames + 10,
                      frame_range=(start, start + num_frames)),
        camera=CameraTrack(intrinsics=np.array([1000.0, 1001.0, 640.5, 359.5]), R=R, t=C,
                           valid=np.ones(num_frames, bool),
                           static=False, scale=1.7, scale_source="metric-depth:test", focal_source="user"),
        people=people, take="take", engine_version="test", backends={"camera": "lite", "body": "lite"},
        settings={"height": 1.75}, warnings=["a warning"],
    )


# --- synthetic SMPL model with the official file layout ------------------------------------------

def _fake_chumpy_module():
    """A stand-in 'chumpy.ch.Ch' class so pickles reference chumpy exactly as the official file does."""
    if "chumpy.ch" in sys.modules and hasattr(sys.modules["chumpy.ch"], "Ch"):
        return sys.modules["chumpy.ch"].Ch
    pkg = types.ModuleType("chumpy")
    mod = types.ModuleType("chumpy.ch")

    class Ch:
        def __init__(self, x):
            self.x = x

    Ch.__module__ = "chumpy.ch"
    Ch.__qualname__ = "Ch"
    mod.Ch = Ch
    pkg.ch = mod
    sys.modules.setdefault("chumpy", pkg)
    sys.modules["chumpy.ch"] = mod
    return Ch


def synthetic_smpl_arrays(rng, num_vertices=120, num_betas=10):
    V = num_vertices
    template = template_rest_joints(1.7)
    # Vertices scattered around the template joints, so J_regressor gives plausible joints.
    owner = rng.integers(0, 24, size=V)
    v_template = template[owner] + rng.normal(scale=0.03, size=(V, 3))
    J_regressor = np.zeros((24, V))
    for j in range(24):
        idx = np.flatnonzero(owner == j)
        if idx.size == 0:
            idx = rng.integers(0, V, size=2)
        w = rng.uniform(0.5, 1.5, size=idx.size)
        J_regressor[j, idx] = w / w.sum()
    weights = rng.uniform(size=(V, 24)) ** 4
    weights[np.arange(V), owner] += 2.0
    weights /= weights.sum(1, keepdims=True)
    kintree = np.stack([np.array(SMPL_PARENTS), np.arange(24)]).astype(np.int64)
    kintree[0, 0] = 4294967295  # as in the official file (uint32 -1)
    return {
        "v_template": v_template,
        "shapedirs": rng.normal(scale=0.01, size=(V, 3, num_betas)),
        "posedirs": rng.normal(scale=0.001, size=(V, 3, 207)),
        "J_regressor": J_regressor,
        "weights": weights,
        "kintree_table": kintree,
        "f": rng.integers(0, V, size=(2 * V, 3)).astype(np.uint32),
        "J": J_regressor @ v_template,
        "bs_type": "lrotmin",
        "bs_style": "lbs",
    }


def write_smpl_pkl(path: Path, arrays: dict) -> Path:
    """Pickle like the official SMPL_NEUTRAL.pkl: chumpy arrays and a scipy csc J_regressor."""
    import scipy.sparse

    Ch = _fake_chumpy_module()
    data = dict(arrays)
    data["v_template"] = Ch(arrays["v_template"])
    data["shapedirs"] = Ch(arrays["shapedirs"])
    data["J_regressor"] = scipy.sparse.csc_matrix(arrays["J_regressor"])
    with open(path, "wb") as fh:
        pickle.dump(data, fh, protocol=2)
    return path


# --- official TRAM output folders -----------------------------------------------------------------

def write_official_folder(folder: Path, rng, num_frames=40, tracks=((0, 5, 30), (2, 12, 40)), layout="current",
                          focal=900.0, size=(640, 360)):
    """A results/<seq> folder with the documented keys. tracks: (k, first frame, end frame)."""
    import torch

    folder.mkdir(parents=True, exist_ok=True)
    (folder / "hps").mkdir(exist_ok=True)
    n = num_frames
    # SLAM world (first camera, OpenCV axes), then a gravity rotation into TRAM's y-up world.
    pred_R = random_rotations(rng, (n,), max_angle=0.3).astype(np.float32)
    pred_T = (np.cumsum(rng.normal(scale=0.05, size=(n, 3)), axis=0)).astype(np.float32)
    pred_R[0], pred_T[0] = np.eye(3), 0
    g = np.diag([1.0, -1.0, -1.0]) @ axis_angle_to_matrix(np.array([0.1, 0.0, 0.05]))
    world_R = (g @ pred_R).astype(np.float32)
    world_T = (pred_T @ g.T).astype(np.float32)
    center = np.array([size[0] / 2, size[1] / 2])
    if layout == "legacy-npz":
        from tram_engine.geometry import matrix_to_quat

        q = matrix_to_quat(pred_R.astype(np.float64))
        scale = 1.7
        traj = np.concatenate([pred_T / scale, q[:, 1:], q[:, :1]], axis=1)
        np.savez(folder / "masked_droid_slam.npz", tstamp=np.arange(0, n, 4), disps=np.ones((3, 4, 4)),
                 traj=traj, img_focal=focal, img_center=center, scale=scale)
        track_name = "vimo_track_{k}.npy"
    else:
        cam = {"pred_cam_R": pred_R, "pred_cam_T": pred_T, "img_focal": np.float64(focal), "img_center": center}
        if layout == "current":
            cam.update({"world_cam_R": world_R, "world_cam_T": world_T, "spec_focal": np.float64(800.0)})
        np.save(folder / "camera.npy", cam, allow_pickle=True)
        track_name = "hps_track_{k}.npy"
    written = {}
    for k, first, end in tracks:
        frames = np.arange(first, end)
        m = len(frames)
        rot = random_rotations(rng, (m, 24), max_angle=0.5)
        rot[:, 0] = np.diag([1.0, -1.0, -1.0]) @ random_rotations(rng, (m,), max_angle=0.3)  # upright-ish in OpenCV
        trans = np.stack([rng.normal(scale=0.2, size=m), rng.normal(scale=0.1, size=m) + 0.2,
                          rng.uniform(3, 6, size=m)], 1)
        hps = {
            "pred_rotmat": torch.tensor(rot, dtype=torch.float32),
            "pred_pose": torch.zeros(m, 144),
            "pred_shape": torch.tensor(rng.normal(scale=0.5, size=(m, 10)), dtype=torch.float32),
            "pred_cam": torch.zeros(m, 3),
            "pred_trans": torch.tensor(trans[:, None, :], dtype=torch.float32),
            "frame": torch.tensor(frames, dtype=torch.int64),
        }
        np.save(folder / "hps" / track_name.format(k=k), hps, allow_pickle=True)
        written[k] = {key: (v.numpy() if hasattr(v, "numpy") else v) for key, v in hps.items()}
    return {"pred_R": pred_R, "pred_T": pred_T, "world_R": world_R, "world_T": world_T, "tracks": written,
            "focal": focal, "center": center}
