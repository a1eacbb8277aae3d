"""Paper body backend: VIMO on each person's boxes, SMPL parameters in the camera frame.

Frames stream from the video once; each run of consecutive detections goes through VIMO's window
schedule with the backbone cached per frame. TRAM drops runs shorter than 16 frames; we pad them
with their last crop instead (and say so in the warnings), so short detections are not lost.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import torch

from ..models.checkpoint import CheckpointError
from ..progress import NullReporter
from ..skeleton import frame_runs
from .lite import BodyTrack
from .smpl_model import SmplModelError
from .smpl_torch import SMPLLayer
from .vimo import VimoConfig, load_vimo
from .vimo.crops import bbox_features, box_centre_scale, camera_translation, crop
from .vimo.windows import SEQ_LEN, run_cached


def resolve_device(device: str) -> torch.device:
    if device == "auto":
        if torch.cuda.is_available():
            return torch.device("cuda")
        if getattr(torch.backends, "mps", None) and torch.backends.mps.is_available():
            return torch.device("mps")
        return torch.device("cpu")
    return torch.device(device)


def has_smpl_buffers(checkpoint: str | Path) -> bool:
    """Whether a VIMO checkpoint carries SMPL's buffers; memory-maps the file, so it reads almost nothing."""
    try:
        obj = torch.load(checkpoint, map_location="cpu", weights_only=True, mmap=True)
    except Exception:  # unreadable files get their clear error from the loader
        return True
    state = obj.get("model", {}) if isinstance(obj, dict) else {}
    return "smpl.v_template" in state


def load_models(checkpoint: str | Path, smpl_file: str | Path | None, device: torch.device,
                config: VimoConfig | None = None):
    """VIMO and the SMPL layer: from the user's SMPL file when given, else the checkpoint's smpl.* buffers."""
    model, state = load_vimo(checkpoint, device, config)
    if smpl_file is not None and Path(smpl_file).is_file():
        smpl = SMPLLayer.from_file(smpl_file)
    else:
        try:
            smpl = SMPLLayer.from_vimo_state(state, source=str(checkpoint))
        except SmplModelError as exc:
            raise CheckpointError(f"{exc}; give the SMPL model file (SMPL_NEUTRAL.pkl) in the models folder") from exc
    return model, smpl.to(device)


def _crops(frames: Iterator, rows: np.ndarray, centres: np.ndarray, scales: np.ndarray, size: int,
           pad_to: int) -> Iterator[torch.Tensor]:
    """Crops for video rows `rows` (increasing), pulling frames from the shared (row, image) iterator."""
    last = None
    for k, row in enumerate(rows):
        for index, image in frames:
            if index == row:
                break
        else:
            raise ValueError(f"the video ended before frame {row}")
        last = torch.from_numpy(crop(image, centres[k], scales[k], size))
        yield last
    for _ in range(pad_to - len(rows)):
        yield last


def estimate_body(frames: Iterator, people, intrinsics: np.ndarray, model, smpl: SMPLLayer,
                  precision: str = "fp32", reporter=None, focal_scale: np.ndarray | None = None) -> BodyTrack:
    """frames: iterator of (video frame index, BGR image) covering the people track's frames in order.
    focal_scale: (people.num_frames,) each frame's focal over `intrinsics`' (a zoom), or None."""
    reporter = reporter or NullReporter()
    device = next(model.parameters()).device
    det = np.flatnonzero(people.detected)
    if len(det) == 0:
        raise ValueError("no person was found in any frame")
    frames_abs = people.start + det
    centres, scales = box_centre_scale(people.boxes[det])
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    # TRAM takes one focal for the clip; a zoom gives each frame its own (the box features and the
    # translation out of the crop are per frame either way).
    zoom = np.ones(len(det)) if focal_scale is None else np.asarray(focal_scale, dtype=np.float64)[det]
    focal = torch.tensor(0.5 * (fx + fy) * zoom, dtype=torch.float32)
    principal = torch.tensor([cx, cy], dtype=torch.float32)
    centre_t = torch.from_numpy(centres).float()
    scale_t = torch.from_numpy(scales).float()
    bbox = bbox_features(centre_t, scale_t, focal, principal)
    size = model.config.image_size[0]
    out = {"rotmat": [], "betas": [], "cam": []}
    warnings = []
    done = 0
    for run in frame_runs(frames_abs):
        L = run.stop - run.start
        run_bbox = bbox[run]
        if L < SEQ_LEN:
            warnings.append(f"frames {frames_abs[run.start]}..{frames_abs[run.stop - 1]}: a run of {L} detections "
                            f"(< {SEQ_LEN}) was padded with its last frame")
            run_bbox = torch.cat([run_bbox, run_bbox[-1:].expand(SEQ_LEN - L, 3)])
        crops = _crops(frames, frames_abs[run], centres[run], scales[run], size, max(L, SEQ_LEN))
        with torch.no_grad():
            res = run_cached(model, (c.to(device) for c in crops), run_bbox.to(device), precision,
                             on_frame=lambda n, base=done: reporter.progress("body", base + min(n, L), len(det),
                                                                             "VIMO"))
        for key in out:
            out[key].append(res[key][:L].float().cpu())
        done += L
    rotmat = torch.cat(out["rotmat"])
    betas = torch.cat(out["betas"])
    transl = camera_translation(torch.cat(out["cam"]), centre_t, scale_t, focal, principal)
    mean_betas = betas.mean(0, keepdim=True)
    rest = smpl.rest_joints(mean_betas.to(smpl.v_template))[0].double().cpu().numpy()
    vis = people.landmarks[det][:, :, 2].mean(axis=1) if people.landmarks.size else np.ones(len(det))
    return BodyTrack(people.track_id, frames_abs, rotmat.double().numpy(), transl.double().numpy(), rest,
                     np.clip(vis, 0, 1), betas=betas.double().numpy(), backend="paper:vimo", warnings=warnings)
