"""Write (atomically) and load (validated) result files."""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from .schema import (
    CAMERA_FIELDS, FORMAT_NAME, FORMAT_VERSION, PERSON_FIELDS, ROTATION_FIELDS, STAGES,
    CameraTrack, PersonTrack, Result, ResultFileError, Source,
)

_ROTATION_TOLERANCE = 1e-3


def _header_dict(result: Result) -> dict:
    s, c = result.source, result.camera
    return {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION if c.focal_scale is not None else 1,
        "engine_version": result.engine_version,
        "take": result.take,
        "source": {
            "video": s.video, "fps": float(s.fps), "width": int(s.width), "height": int(s.height),
            "frame_count": int(s.frame_count), "frame_range": [int(s.frame_range[0]), int(s.frame_range[1])],
            **({"capture_fps": float(s.capture_fps)} if s.capture_fps else {}),
        },
        "backends": dict(result.backends),
        "settings": result.settings,
        "camera": {
            "static": bool(c.static), "scale": float(c.scale), "scale_source": c.scale_source,
            "focal_source": c.focal_source,
        },
        "people": [
            {"id": int(p.track_id), "name": p.name, "body_model": p.body_model} for p in result.people
        ],
        "world": {"up": "+Z", "units": "m", "camera_axes": "opencv", "floor_z": 0.0,
                  "camera_pose": "camera-to-world"},
        "warnings": list(result.warnings),
        "extra": result.extra,
    }


def save_result(result: Result, path: str | os.PathLike) -> Path:
    """Validate, then write atomically: a temp file in the same folder renamed over `path`."""
    path = Path(path)
    _validate(result, str(path))
    arrays: dict[str, np.ndarray] = {}
    header = json.dumps(_header_dict(result), indent=1, default=_json_default).encode("utf-8")
    arrays["header"] = np.frombuffer(header, dtype=np.uint8)
    cam = result.camera
    arrays["camera/intrinsics"] = np.asarray(cam.intrinsics, dtype=np.float64)
    arrays["camera/R"] = np.asarray(cam.R, dtype=np.float64)
    arrays["camera/t"] = np.asarray(cam.t, dtype=np.float64)
    arrays["camera/valid"] = np.asarray(cam.valid, dtype=bool)
    if cam.focal_scale is not None:
        arrays["camera/focal_scale"] = np.asarray(cam.focal_scale, dtype=np.float64)
    for k, person in enumerate(result.people):
        for name, (_, kind) in PERSON_FIELDS.items():
            value = getattr(person, name)
            dtype = {"f": np.float32, "i": np.int64, "b": bool}[kind]
            arrays[f"people/{k}/{name}"] = np.asarray(value, dtype=dtype)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".partial", dir=path.parent)
    except OSError as exc:
        raise ResultFileError(f"{path}: cannot write the result there ({exc.strerror or exc})") from exc
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)       # as open() would make it: mkstemp's 0600 hides it from others
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(exc, OSError):      # disk full, quota, I/O error: say so; the old file is untouched
            raise ResultFileError(f"{path}: writing the result failed ({exc.strerror or exc}); "
                                  "any earlier file there is unchanged") from exc
        raise
    return path


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON-serialisable: {type(value).__name__}")


def load_result(path: str | os.PathLike) -> Result:
    """Load and validate; every problem raises ResultFileError naming the file and the field."""
    path = Path(path)
    where = str(path)
    if not path.is_file():
        raise ResultFileError(f"{where}: no such result file")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {name: z[name] for name in z.files}
    except (zipfile.BadZipFile, OSError, ValueError, EOFError, KeyError) as exc:
        raise ResultFileError(f"{where}: not a readable result file (truncated or corrupt: {exc})") from exc
    if "header" not in arrays:
        raise ResultFileError(f"{where}: missing field 'header' (not a TRAM result file?)")
    try:
        header = json.loads(arrays["header"].tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ResultFileError(f"{where}: field 'header' is not valid JSON ({exc})") from exc
    if not isinstance(header, dict) or header.get("format") != FORMAT_NAME:
        raise ResultFileError(f"{where}: field 'header.format' is {header.get('format')!r}, expected {FORMAT_NAME!r}")
    version = header.get("version")
    if not isinstance(version, int) or version < 1:
        raise ResultFileError(f"{where}: field 'header.version' is {version!r}, expected a positive integer")
    if version > FORMAT_VERSION:
        raise ResultFileError(
            f"{where}: field 'header.version' is {version}, newer than this reader ({FORMAT_VERSION}); "
            "update the TRAM engine / extension")
    try:
        result = _from_parts(header, arrays, where)
    except (KeyError, TypeError, ValueError) as exc:
        if isinstance(exc, ResultFileError):
            raise
        raise ResultFileError(f"{where}: malformed header ({exc!r})") from exc
    _validate(result, where)
    return result


def _need(arrays: dict, name: str, where: str) -> np.ndarray:
    if name not in arrays:
        raise ResultFileError(f"{where}: missing field '{name}'")
    return arrays[name]


def _from_parts(header: dict, arrays: dict, where: str) -> Result:
    src = header["source"]
    source = Source(
        video=str(src["video"]), fps=float(src["fps"]), width=int(src["width"]), height=int(src["height"]),
        frame_count=int(src["frame_count"]),
        frame_range=(int(src["frame_range"][0]), int(src["frame_range"][1])),
        capture_fps=float(src["capture_fps"]) if src.get("capture_fps") is not None else None,
    )
    cam_meta = header.get("camera", {})
    camera = CameraTrack(
        intrinsics=_need(arrays, "camera/intrinsics", where),
        R=_need(arrays, "camera/R", where),
        t=_need(arrays, "camera/t", where),
        valid=_need(arrays, "camera/valid", where),
        static=bool(cam_meta.get("static", False)),
        scale=float(cam_meta.get("scale", 1.0)),
        scale_source=str(cam_meta.get("scale_source", "unknown")),
        focal_source=str(cam_meta.get("focal_source", "unknown")),
        focal_scale=arrays.get("camera/focal_scale"),
    )
    people = []
    for k, meta in enumerate(header.get("people", [])):
        fields = {name: _need(arrays, f"people/{k}/{name}", where) for name in PERSON_FIELDS}
        people.append(PersonTrack(track_id=int(meta["id"]), name=str(meta.get("name", "")),
                                  body_model=str(meta.get("body_model", "smpl")), **fields))
    return Result(
        source=source, camera=camera, people=people, take=str(header.get("take", "")),
        engine_version=str(header.get("engine_version", "")), backends=dict(header.get("backends", {})),
        settings=dict(header.get("settings", {})), warnings=list(header.get("warnings", [])),
        extra=dict(header.get("extra", {})),
    )


def _check_array(value, name: str, shape_spec, kind: str, dims: dict, where: str) -> np.ndarray:
    arr = np.asarray(value)
    ok_kind = {"f": np.issubdtype(arr.dtype, np.floating),
               "i": np.issubdtype(arr.dtype, np.integer),
               "b": arr.dtype == np.bool_}[kind]
    if not ok_kind:
        want = {"f": "float", "i": "integer", "b": "bool"}[kind]
        raise ResultFileError(f"{where}: field '{name}' has dtype {arr.dtype}, expected {want}")
    if arr.ndim != len(shape_spec):
        raise ResultFileError(f"{where}: field '{name}' has shape {arr.shape}, expected {_fmt(shape_spec, dims)}")
    for axis, (got, want) in enumerate(zip(arr.shape, shape_spec)):
        if isinstance(want, str):
            if want not in dims:
                dims[want] = got
            elif dims[want] != got:
                raise ResultFileError(
                    f"{where}: field '{name}' has shape {arr.shape}, expected {_fmt(shape_spec, dims)}")
        elif got != want:
            raise ResultFileError(f"{where}: field '{name}' has shape {arr.shape}, expected {_fmt(shape_spec, dims)}")
    if kind == "f" and not np.all(np.isfinite(arr)):
        bad = int(np.size(arr) - np.count_nonzero(np.isfinite(arr)))
        raise ResultFileError(f"{where}: field '{name}' has {bad} non-finite value(s) (NaN or inf)")
    return arr


def _fmt(shape_spec, dims) -> str:
    return "(" + ", ".join(str(dims.get(d, d)) if isinstance(d, str) else str(d) for d in shape_spec) + ")"


def _check_rotations(arr: np.ndarray, name: str, where: str) -> None:
    if arr.size == 0:
        return
    R = arr.astype(np.float64)
    err = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max()
    det = np.linalg.det(R)
    if err > _ROTATION_TOLERANCE or np.abs(det - 1.0).max() > _ROTATION_TOLERANCE:
        raise ResultFileError(f"{where}: field '{name}' holds matrices that are not rotations "
                              f"(orthonormality error {err:.2g}, det range {det.min():.3f}..{det.max():.3f})")


def _validate(result: Result, where: str) -> None:
    s = result.source
    if not (np.isfinite(s.fps) and s.fps > 0):
        raise ResultFileError(f"{where}: field 'source.fps' is {s.fps!r}, expected a positive number")
    if s.capture_fps is not None and not (np.isfinite(s.capture_fps) and s.capture_fps > 0):
        raise ResultFileError(f"{where}: field 'source.capture_fps' is {s.capture_fps!r}, expected a positive number "
                              "(or no field: filmed at the rate it plays)")
    if s.width <= 0 or s.height <= 0:
        raise ResultFileError(f"{where}: field 'source.width/height' is {s.width}x{s.height}, expected positive")
    start, end = s.frame_range
    if not (0 <= start < end) or (s.frame_count > 0 and end > s.frame_count):
        raise ResultFileError(f"{where}: field 'source.frame_range' is {list(s.frame_range)}, "
                              f"expected 0 <= start < end <= frame_count ({s.frame_count})")
    for stage in result.backends:
        if stage not in STAGES:
            raise ResultFileError(f"{where}: field 'backends' names unknown stage {stage!r} "
                                  f"(stages: {', '.join(STAGES)})")
    dims = {"F": s.num_frames}
    cam = result.camera
    for name, (shape, kind) in CAMERA_FIELDS.items():
        _check_array(getattr(cam, name), f"camera/{name}", shape, kind, dims, where)
    _check_rotations(np.asarray(cam.R), "camera/R", where)
    fx, fy = float(cam.intrinsics[0]), float(cam.intrinsics[1])
    if fx <= 0 or fy <= 0:
        raise ResultFileError(f"{where}: field 'camera/intrinsics' has a non-positive focal length ({fx}, {fy})")
    if cam.focal_scale is not None:
        zoom = _check_array(cam.focal_scale, "camera/focal_scale", ("F",), "f", dims, where)
        if np.any(zoom <= 0):
            raise ResultFileError(f"{where}: field 'camera/focal_scale' has a non-positive value "
                                  f"({float(zoom.min()):g}): it multiplies the focal length")
    if not (np.isfinite(cam.scale) and cam.scale > 0):
        raise ResultFileError(f"{where}: field 'camera.scale' is {cam.scale!r}, expected a positive number")
    ids = set()
    for k, person in enumerate(result.people):
        pdims: dict = {}
        for name, (shape, kind) in PERSON_FIELDS.items():
            arr = _check_array(getattr(person, name), f"people/{k}/{name}", shape, kind, pdims, where)
            if name in ROTATION_FIELDS:
                _check_rotations(arr, f"people/{k}/{name}", where)
        frames = np.asarray(person.frames)
        if frames.size and (np.any(np.diff(frames) <= 0) or frames[0] < start or frames[-1] >= end):
            raise ResultFileError(f"{where}: field 'people/{k}/frames' must be strictly increasing video frame "
                                  f"indices inside frame_range {list(s.frame_range)}")
        if person.body_model not in ("smpl", "skeleton"):
            raise ResultFileError(f"{where}: field 'people/{k}.body_model' is {person.body_model!r}, "
                                  "expected 'smpl' or 'skeleton'")
        if person.track_id in ids:
            raise ResultFileError(f"{where}: field 'people/{k}.id' repeats track id {person.track_id}")
        ids.add(person.track_id)
