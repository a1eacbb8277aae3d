"""Import official TRAM output folders (results/<seq>/) into the result contract.

Layouts (tram-facts.md section 2.6):
  current (2025-02 on): camera.npy with pred_cam_* and gravity-aligned world_cam_*, hps/hps_track_k.npy
  2024-08 .. 2025-02:   camera.npy with pred_cam_* only (no gravity), hps/hps_track_k.npy
  2024-04 .. 2024-08:   masked_droid_slam.npz (traj unscaled + scale), hps/vimo_track_k.npy
hps files hold torch tensors; they are read without torch (safe_pickle).
numpy-only: the Blender extension imports folders with this module.
"""

from __future__ import annotations

import re
import struct
from pathlib import Path

import numpy as np

from .. import __version__
from ..contract.safe_pickle import load_npy_object
from ..contract.schema import CameraTrack, Result, ResultFileError, Source
from ..conventions import A_FIRST_CAMERA, A_YUP
from ..geometry import quat_to_matrix
from ..skeleton import template_rest_joints
from ..world.compose import compose_person, floor_height_from_feet, shift_result_vertically

_TRACK_FILE = re.compile(r"^(?:hps|vimo)_track_(\d+)\.npy$")


def is_official_folder(folder: str | Path) -> bool:
    folder = Path(folder)
    return folder.is_dir() and ((folder / "camera.npy").is_file() or (folder / "masked_droid_slam.npz").is_file())


def import_official_folder(folder: str | Path, fps: float | None, *, video: str | None = None,
                           smpl_model=None, width: int | None = None, height: int | None = None,
                           take: str | None = None) -> Result:
    """Read a TRAM results folder. fps is required: TRAM never stores it (read it from the video).

    smpl_model: an SmplModelData (tram_engine.body.smpl_model) for exact rest joints; without it a
    generic skeleton is used and a warning says so.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ResultFileError(f"{folder}: not a folder")
    warnings: list[str] = []
    R, C, focal, center, layout, scale = _read_camera(folder, warnings)
    n = len(R)
    if fps is None or not np.isfinite(fps) or fps <= 0:
        raise ResultFileError(f"{folder}: frame rate unknown (TRAM does not store it); "
                              "pass the source video or an explicit fps")
    if width is None or height is None:
        width, height = _image_size(folder, center)
    static = bool(np.allclose(R, np.eye(3), atol=1e-7) and np.allclose(C, 0.0, atol=1e-9))
    camera = CameraTrack(
        intrinsics=np.array([focal, focal, center[0], center[1]], dtype=np.float64),
        R=R, t=C, valid=np.ones(n, bool), static=static, scale=scale,
        scale_source="tram-official:zoedepth" if layout != "legacy-npz" else "tram-official:zoedepth (legacy)",
        focal_source="tram-official",
    )
    people = []
    if smpl_model is None:
        rest_template = template_rest_joints()
    for path in _track_files(folder):
        k = int(_TRACK_FILE.match(path.name).group(1))
        hps = load_npy_object(path)
        if not isinstance(hps, dict):
            raise ResultFileError(f"{path}: expected a dict of arrays, got {type(hps).__name__}")
        for key in ("pred_rotmat", "pred_shape", "pred_trans", "frame"):
            if key not in hps:
                raise ResultFileError(f"{path}: missing field '{key}'")
        rotmat = np.asarray(hps["pred_rotmat"], dtype=np.float64)
        betas = np.asarray(hps["pred_shape"], dtype=np.float64)
        trans = np.asarray(hps["pred_trans"], dtype=np.float64).reshape(-1, 3)
        frames = np.asarray(hps["frame"]).astype(np.int64).reshape(-1)
        m = len(frames)
        if rotmat.shape != (m, 24, 3, 3) or betas.shape[0] != m or trans.shape != (m, 3):
            raise ResultFileError(f"{path}: inconsistent shapes pred_rotmat {rotmat.shape}, pred_shape {betas.shape}, "
                                  f"pred_trans {np.shape(hps['pred_trans'])}, frame {frames.shape}")
        if m and (frames.min() < 0 or frames.max() >= n):
            raise ResultFileError(f"{path}: field 'frame' indexes frames outside the camera's 0..{n - 1}")
        if not np.all(np.isfinite(rotmat)) or not np.all(np.isfinite(trans)):
            raise ResultFileError(f"{path}: NaN or inf in pred_rotmat / pred_trans")
        order = np.argsort(frames, kind="stable")
        frames, rotmat, betas, trans = frames[order], rotmat[order], betas[order], trans[order]
        # The official composition uses the track's mean betas (tram-facts.md 1.9).
        mean_betas = betas.mean(axis=0) if m else np.zeros(betas.shape[-1] if betas.ndim == 2 else 10)
        rest = smpl_model.rest_joints(mean_betas) if smpl_model is not None else rest_template
        betas10 = np.zeros((m, 10))
        betas10[:, : min(10, betas.shape[1])] = mean_betas[:10]
        people.append(compose_person(
            track_id=k, frames=frames, rotmats_cam=rotmat, transl_cam=trans, rest_joints=rest,
            cam_R=R[frames], cam_t=C[frames], betas=betas10, body_model="smpl", name=f"person_{k}"))
    if smpl_model is None and people:
        warnings.append("no SMPL model file given: joint positions use a generic 1.70 m skeleton, "
                        "not the person's SMPL shape")
    result = Result(
        source=Source(video=str(video or folder), fps=float(fps), width=int(width), height=int(height),
                      frame_count=n, frame_range=(0, n)),
        camera=camera, people=people, take=take or folder.name, engine_version=__version__,
        backends={"people": "tram-official", "camera": "tram-official:masked-droid-slam",
                  "scale": "tram-official:zoedepth", "body": "tram-official:vimo", "world": "import"},
        settings={"imported_from": str(folder), "layout": layout},
        warnings=warnings,
    )
    floor = floor_height_from_feet(people)
    if floor is not None:
        shift_result_vertically(result, -floor)
        result.extra["floor_shift_m"] = -floor
    return result


def _track_files(folder: Path) -> list[Path]:
    hps = folder / "hps"
    if not hps.is_dir():
        return []
    files = [p for p in hps.iterdir() if _TRACK_FILE.match(p.name)]
    return sorted(files, key=lambda p: int(_TRACK_FILE.match(p.name).group(1)))


def _read_camera(folder: Path, warnings: list[str]):
    cam_file = folder / "camera.npy"
    if cam_file.is_file():
        cam = load_npy_object(cam_file)
        if not isinstance(cam, dict):
            raise ResultFileError(f"{cam_file}: expected a dict, got {type(cam).__name__}")
        for key in ("pred_cam_R", "pred_cam_T", "img_focal", "img_center"):
            if key not in cam:
                raise ResultFileError(f"{cam_file}: missing field '{key}'")
        if "world_cam_R" in cam and "world_cam_T" in cam:
            R = A_YUP @ _rot_array(cam["world_cam_R"], cam_file, "world_cam_R")
            C = _vec_array(cam["world_cam_T"], cam_file, "world_cam_T", len(R)) @ A_YUP.T
            layout = "camera.npy (gravity-aligned)"
        else:
            R = A_FIRST_CAMERA @ _rot_array(cam["pred_cam_R"], cam_file, "pred_cam_R")
            C = _vec_array(cam["pred_cam_T"], cam_file, "pred_cam_T", len(R)) @ A_FIRST_CAMERA.T
            layout = "camera.npy (no gravity)"
            warnings.append("this TRAM output has no gravity alignment: up is the first camera's up")
        return R, C, float(np.asarray(cam["img_focal"])), _center(cam["img_center"], cam_file), layout, 1.0
    legacy = folder / "masked_droid_slam.npz"
    if legacy.is_file():
        try:
            with np.load(legacy, allow_pickle=False) as z:
                traj, focal, center = z["traj"], z["img_focal"], z["img_center"]
                scale = float(z["scale"]) if "scale" in z.files else 1.0
        except KeyError as exc:
            raise ResultFileError(f"{legacy}: missing field {exc}") from exc
        traj = np.asarray(traj, dtype=np.float64)
        if traj.ndim != 2 or traj.shape[1] != 7 or not np.all(np.isfinite(traj)):
            raise ResultFileError(f"{legacy}: field 'traj' must be finite (N,7), got {traj.shape}")
        quat_wxyz = traj[:, [6, 3, 4, 5]]
        R = A_FIRST_CAMERA @ quat_to_matrix(quat_wxyz)
        C = (traj[:, :3] * scale) @ A_FIRST_CAMERA.T
        warnings.append("legacy TRAM output (masked_droid_slam.npz): no gravity alignment")
        return R, C, float(focal), _center(center, legacy), "legacy-npz", scale
    raise ResultFileError(f"{folder}: not a TRAM results folder (no camera.npy or masked_droid_slam.npz)")


def _rot_array(value, path, key) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] != (3, 3) or not np.all(np.isfinite(arr)):
        raise ResultFileError(f"{path}: field '{key}' must be finite (N,3,3), got {arr.shape}")
    return arr


def _vec_array(value, path, key, n) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64).reshape(-1, 3) if np.size(value) == 3 * n else None
    if arr is None or not np.all(np.isfinite(arr)):
        raise ResultFileError(f"{path}: field '{key}' must be finite ({n},3), got {np.shape(value)}")
    return arr


def _center(value, path) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.shape != (2,):
        raise ResultFileError(f"{path}: field 'img_center' must hold 2 numbers, got {np.shape(value)}")
    return arr


def _image_size(folder: Path, center: np.ndarray) -> tuple[int, int]:
    images = folder / "images"
    if images.is_dir():
        first = sorted(images.glob("*.jpg"))
        if first:
            size = jpeg_size(first[0])
            if size:
                return size
    # TRAM's principal point is always the image centre.
    return int(round(2 * center[0])), int(round(2 * center[1]))


def jpeg_size(path: Path) -> tuple[int, int] | None:
    """(width, height) from a JPEG's frame header, without an image library."""
    with open(path, "rb") as fh:
        if fh.read(2) != b"\xff\xd8":
            return None
        while True:
            byte = fh.read(1)
            while byte and byte != b"\xff":
                byte = fh.read(1)
            while byte == b"\xff":
                byte = fh.read(1)
            if not byte:
                return None
            marker = byte[0]
            if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
                continue
            (length,) = struct.unpack(">H", fh.read(2))
            if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
                _, h, w = struct.unpack(">BHH", fh.read(5))
                return int(w), int(h)
            fh.seek(length - 2, 1)
