"""`tram reconstruct`: video -> people -> camera -> scale -> body -> world -> result file.

Each stage's output is cached in a folder next to the result (`<result>.tram-cache/`), keyed by
everything it depends on, so a re-run after a crash or a changed setting redoes only what
changed. Frames stream from the video (two passes: people, then camera); nothing holds the whole
video at full resolution.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from . import __version__
from .body.lite import FIT_VERSION as LITE_FIT_VERSION
from .body.lite import BodyTrack, fit_body, smpl_keypoints
from .camera.base import CameraEstimate
from .camera.lens import focal_pixels
from .camera.lite import BACKEND as LITE_CAMERA_BACKEND
from .contract import Result, save_result
from .people import detect_people, load_people, save_people, select_people
from .people.lite import BACKEND as PEOPLE_BACKEND
from .people.lite import resolve_detector
from .people.paper.stage import BACKEND as PAPER_PEOPLE_BACKEND
from .people.paper.stage import MODEL_FILES as PAPER_PEOPLE_FILES
from .progress import NullReporter
from .video import open_frames
from .video.fisheye import write_pinhole_video
from .world.scene import compose_world, jsonable


BACKENDS = ("lite", "paper")


class NoPersonError(ValueError):
    pass


@dataclass
class ReconstructOptions:
    backend: str = "lite"
    frames: str = "decoded"          # "tram": every frame through JPEG q95 and back, as TRAM reads its frames
    start: int = 0
    end: int | None = None
    focal: float | None = None       # the lens, when the user knows it (tram_engine.camera.lens): pixels,
    fov: float | None = None         # the horizontal field of view in degrees,
    lens_mm: float | None = None     # or millimetres (35 mm equivalent, or with the sensor's width)
    sensor_width_mm: float | None = None
    capture_fps: float | None = None  # the rate the footage was filmed at, where it plays at another (slow motion)
    height: float | None = None
    device: str = "auto"
    precision: str = "fp32"          # paper networks: fp32, bf16 or fp16 (autocast)
    depth_model: str = "zoedepth"    # paper metric scale: a tram_engine.depth model, or "none" (scale from people)
    camera_backend: str | None = None   # per-stage override of `backend` (e.g. VIMO with the lite camera)
    body_backend: str | None = None
    people_backend: str | None = None
    models: str | None = None
    cache_dir: str | None = None
    min_detected_fraction: float = 0.2   # of the main person's frames
    people: str = "all"              # all, main, or N: the N most prominent people
    max_people: int = 8              # beyond it the most prominent, with a warning
    fisheye: float | str | None = None   # "auto" (focal measured) or its focal in pixels: frames are undistorted

    def stage_backend(self, stage: str) -> str:
        if stage == "people":    # TRAM's people stage is opt-in until it is complete
            return self.people_backend or "lite"
        return {"camera": self.camera_backend, "body": self.body_backend}.get(stage) or self.backend


def _key(*parts) -> str:
    text = json.dumps(parts, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


class _Stage:
    """A cached stage folder: <cache>/<name>-<key>/ with a DONE marker written last. DONE holds the
    digest of the stage's product, which the later stages' keys include: a stage redone under the same
    key (a release that changed its code but not its key) then redoes the stages after it."""

    def __init__(self, cache: Path, name: str, key: str):
        self.dir = cache / f"{name}-{key}"
        self.name = name

    @property
    def done(self) -> bool:
        return (self.dir / "DONE").is_file()

    @property
    def digest(self) -> str:
        return (self.dir / "DONE").read_text().strip()

    def begin(self) -> Path:
        if self.dir.exists():
            shutil.rmtree(self.dir)
        self.dir.mkdir(parents=True)
        return self.dir

    def finish(self, product: Path | None = None) -> None:
        digest = hashlib.sha256(product.read_bytes()).hexdigest()[:16] if product else "ok"
        (self.dir / "DONE").write_text(f"{digest}\n")


def _file_fingerprint(path: Path) -> dict:
    st = path.stat()
    return {"path": str(path.resolve()), "size": st.st_size, "mtime": int(st.st_mtime)}


def reconstruct(video: str | Path, output: str | Path, options: ReconstructOptions | None = None,
                reporter=None) -> Result:
    options = options or ReconstructOptions()
    reporter = reporter or NullReporter()
    for name in (options.backend, options.people_backend, options.camera_backend, options.body_backend):
        if name is not None and name not in BACKENDS:
            raise ValueError(f"backend {name!r} is not known (available: {', '.join(BACKENDS)})")
    camera_backend, body_backend = options.stage_backend("camera"), options.stage_backend("body")
    people_backend = options.stage_backend("people")
    if people_backend == "paper" and body_backend == "lite":
        raise ValueError("the lite body fit needs BlazePose's landmarks, which TRAM's people stage does not give: "
                         "use --body-backend paper, or --people-backend lite")
    paper_files = _paper_files(options)
    precision_warnings = _precision_warnings(options) if paper_files else []
    for message in precision_warnings:
        reporter.warning(message)
    video = Path(video)
    source = open_frames(video, mode=options.frames)
    start = options.start
    end = min(options.end or source.frame_count, source.frame_count)
    if not 0 <= start < end:
        raise ValueError(f"{video}: frame range {start}..{end} is empty (the video has {source.frame_count} frames)")
    focal = focal_pixels(source.width, source.height, options.focal, options.fov, options.lens_mm,
                         options.sensor_width_mm)
    if options.capture_fps is not None and not options.capture_fps > 0:
        raise ValueError(f"--capture-fps {options.capture_fps:g}: the rate it was filmed at must be positive")
    # After the checks of what was given: a bad option fails before the frames are read.
    lens, lens_info, lens_warnings = _fisheye_lens(source, start, end, options, focal)
    if lens is not None:
        source = replace(source, lens=lens)
        focal = lens.focal          # the undistorted picture's focal is the fisheye's
    for message in lens_warnings:
        reporter.warning(message)
    output = Path(output)
    result_path = output if output.suffix == ".npz" else output.with_suffix(".npz")
    cache = Path(options.cache_dir) if options.cache_dir else result_path.parent / f"{result_path.stem}.tram-cache"
    cache.mkdir(parents=True, exist_ok=True)
    fingerprint = _file_fingerprint(video)
    W, H = source.width, source.height
    total = end - start

    # Every person is tracked and cached; which of them are reconstructed is chosen after.
    people_key = (PEOPLE_BACKEND, resolve_detector("auto", options.models)[0]) if people_backend == "lite" else (
        PAPER_PEOPLE_BACKEND, *(_file_fingerprint(paper_files[name]) for name in PAPER_PEOPLE_FILES), options.precision)
    people_stage = _Stage(cache, "people", _key(__version__, fingerprint, start, end, *people_key,
                                                *(("frames", options.frames),) if options.frames != "decoded" else (),
                                                *(("fisheye", lens.focal),) if lens is not None else ()))
    if people_stage.done:
        people = load_people(people_stage.dir / "people.npz")
    else:
        folder = people_stage.begin()
        frames = (img for _, img in source.frames(start, end))
        if people_backend == "paper":
            people = _paper_people(frames, folder, (W, H), start, total, paper_files, options, reporter)
        else:
            people = detect_people(frames, folder, (W, H), start=start, reporter=reporter, total=total,
                                   fps=source.fps or 30.0, models_dir=options.models)
        save_people(people, folder / "people.npz")
        people_stage.finish(folder / "people.npz")
    tracks, selection_warnings = select_people(people.tracks, options.people, options.max_people)
    # the person finder not installed (BlazePose alone ran), tracks left out as false poses
    selection_warnings[:0] = people.stats.get("warnings", [])
    if not tracks:
        raise NoPersonError(f"{video}: no person found in frames {start}..{end - 1}")
    detected = float(tracks[0].detected.mean())
    if detected < options.min_detected_fraction:
        raise NoPersonError(f"{video}: a person was found in only {100 * detected:.0f}% of the frames "
                            "(too small, hidden or out of view)")
    for message in selection_warnings:
        reporter.warning(message)

    depth_key = ("depth", options.depth_model, _file_fingerprint(paper_files["depth"]), options.precision) \
        if paper_files.get("depth") else ()
    camera_key = ("paper:droid", _file_fingerprint(paper_files["droid"])) if camera_backend == "paper" else (
        "lite", LITE_CAMERA_BACKEND)
    people_made = (people_stage.dir.name, people_stage.digest)
    camera_stage = _Stage(cache, "camera", _key(*people_made, focal, *camera_key, *depth_key))
    if camera_stage.done:
        camera = _load_camera(camera_stage.dir / "camera.npz")
    else:
        from .camera import estimate_camera

        folder = camera_stage.begin()
        masks = (people.mask(i) for i in range(start, end))      # every person, not only the reconstructed
        device = None
        if camera_backend == "paper":
            from .body.paper import resolve_device

            device = str(resolve_device(options.device))
        camera = estimate_camera((img for _, img in source.frames(start, end)), masks, focal=focal,
                                 reporter=reporter, start=start, workdir=str(folder / "work"),
                                 backend=camera_backend, weights=paper_files.get("droid"),
                                 device=device)
        if lens is not None:
            camera.focal_source = f"fisheye:{lens_info['focal_source']}"
        shutil.rmtree(folder / "work", ignore_errors=True)
        if paper_files.get("depth") and not camera.static:
            _depth_scale(camera, source, start, end, people, options, reporter)
        _save_camera(camera, folder / "camera.npz")
        camera_stage.finish(folder / "camera.npz")

    body_key = (LITE_FIT_VERSION, options.height) if body_backend == "lite" else (
        "vimo", _file_fingerprint(paper_files["vimo"]), str(paper_files.get("smpl")), options.precision)
    track_ids = [t.track_id for t in tracks]
    camera_made = (camera_stage.dir.name, camera_stage.digest)
    body_stage = _Stage(cache, "body", _key(*people_made, *camera_made, track_ids, *body_key))
    if body_stage.done:
        bodies = [_load_body(body_stage.dir / f"body_{i}.npz") for i in track_ids]
    else:
        folder = body_stage.begin()
        bodies = []
        if body_backend == "paper":
            from .body.paper import load_models, resolve_device

            reporter.progress("body", 0, sum(int(t.detected.sum()) for t in tracks), "loading VIMO")
            model, smpl = load_models(paper_files["vimo"], paper_files["smpl"], resolve_device(options.device))
        for n, track in enumerate(tracks):
            if body_backend == "lite":
                reporter.progress("body", n, len(tracks), f"fitting the skeleton of person {track.track_id}")
                # The given height is the main person's.
                body = fit_body(track, camera.intrinsics, height_m=options.height if n == 0 else None,
                                focal_scale=_track_focal_scale(camera, track))
            else:
                body = _vimo_body(source, start, end, track, camera, model, smpl, options, reporter)
            _save_body(body, folder / f"body_{track.track_id}.npz")
            bodies.append(body)
        body_stage.finish()
        reporter.progress("body", len(tracks), len(tracks), "done")

    reporter.progress("world", 0, 1, "composing")
    # TRAM's people stage gives boxes and masks, no 2D keypoints to judge a reprojection or stance by.
    keypoints = {t.track_id: smpl_keypoints(t) for t in tracks if t.landmarks[..., 2].any()}
    result = compose_world(camera, bodies, source, video, (start, end), options, keypoints)
    result.warnings += precision_warnings + lens_warnings + selection_warnings
    if lens is not None:
        # The Blender camera's background: the picture the camera and the people were fitted to.
        pinhole_video = result_path.with_name(f"{result_path.stem}.undistorted.mp4")
        reporter.progress("world", 0, 1, "writing the undistorted video")
        write_pinhole_video(source, start, end, pinhole_video)
        lens_info.update(undistorted_video=str(pinhole_video.resolve()), undistorted_first_frame=start)
    if lens_info:
        result.extra["lens"] = lens_info
    result.extra["people"] = {"tracked": len(people.tracks), "reconstructed": track_ids, **people.stats}
    _say_what_is_implausible(result, keypoints)
    save_result(result, result_path)
    reporter.progress("world", 1, 1, "done")
    return result


def _fisheye_lens(source, start: int, end: int, options: ReconstructOptions, focal: float | None):
    """(FisheyeLens or None, the result's lens entry, warnings). Without --fisheye the frames are only
    looked at: edges that a fisheye's undistortion straightens give a warning."""
    from .video.fisheye import FisheyeLens, measure_fisheye, sample_frames

    choice = options.fisheye
    centre = (source.width / 2, source.height / 2)
    if choice is None:
        measured = measure_fisheye(sample_frames(source, start, end))
        if not measured.fisheye_like:
            return None, {}, []
        info = {"model": "pinhole", "plumb_line_focal_px": measured.focal, "plumb_line_ratio": measured.ratio}
        return None, info, [
            f"straight lines in the picture bend as through a fisheye lens (undistorted at {measured.focal:.0f} px "
            f"they come out {1 - measured.ratio:.0%} straighter): if it is one, give --fisheye (in Blender, Lens: "
            "Fisheye), or the camera, the floor and the people's depth are bent with it"]
    if focal is not None:
        raise ValueError("--fisheye takes the fisheye's own focal (--fisheye PX): give it instead of "
                         "--focal, --fov or --lens")
    warnings = []
    if choice == "auto":
        measured = measure_fisheye(sample_frames(source, start, end))
        if measured.focal is not None:
            f, how = measured.focal, "plumb-line"
            if not measured.fisheye_like:
                warnings.append(f"the picture's edges barely say the fisheye's focal ({measured.pieces} straight "
                                f"pieces, {1 - measured.ratio:.0%} straighter at {f:.0f} px): give --fisheye PX if you "
                                "know it")
        else:
            # An action camera's fisheye: about 120 degrees across the long side.
            f, how = max(source.width, source.height) / 2 / np.radians(60), "assumed"
            warnings.append(f"no straight edges to measure the fisheye by: a 120-degree fisheye ({f:.0f} px) is "
                            "assumed; give --fisheye PX if you know it")
    else:
        f, how = float(choice), "user"
        if not np.isfinite(f) or f <= 0:
            raise ValueError(f"--fisheye {choice}: the fisheye's focal must be a positive number of pixels")
    warnings.append(f"the frames were undistorted as through an equidistant fisheye of {f:.0f} px: the camera and "
                    "the people fit the undistorted picture (written beside the result as .undistorted.mp4, the "
                    "Blender camera's background), not the original video's edges")
    return FisheyeLens(f, centre), {"model": "fisheye-equidistant", "focal_px": f, "focal_source": how}, warnings


def _say_what_is_implausible(result: Result, keypoints: dict) -> None:
    """Every number the real-footage checks find implausible becomes a specific warning, unless a
    warning already covers it, and a measured telephoto lens is said; the verdict goes into the
    result's extra."""
    from .metrics.plausibility import evaluate, measured_telephoto

    numbers, verdict = evaluate(result, keypoints)
    cam = numbers["camera"]
    if measured_telephoto(cam):
        narrow, wide = cam["fov_long_consistent_deg"]
        result.warnings.append(f"a telephoto lens: the camera's motion measures {cam['fov_long_deg']:.0f} degrees "
                               f"across the picture's long side ({narrow:.0f}-{wide:.0f} fit as well), narrower than "
                               "any phone's main lens (a zoom or a broadcast lens)")
    for finding in verdict.silent:
        result.warnings.append(f"implausible {finding.check} ({finding.subject}): {finding.value:.3g}, "
                               f"plausible {finding.bound}")
    result.extra["checks"] = verdict.to_dict()


def _track_focal_scale(camera: CameraEstimate, track) -> np.ndarray | None:
    """The camera's focal scale (a zoom) on the people track's frames, or None for a fixed lens."""
    if camera.focal_scale is None:
        return None
    return np.asarray(camera.focal_scale)[np.arange(track.num_frames) + track.start - camera.start]


def _save_camera(est: CameraEstimate, path: Path) -> None:
    meta = {"start": est.start, "image_size": list(est.image_size), "static": est.static,
            "focal_source": est.focal_source, "keyframes": est.keyframes, "scale": est.scale,
            "scale_source": est.scale_source, "gravity_aligned": est.gravity_aligned, "warnings": est.warnings,
            "stats": jsonable(est.stats)}
    zoom = {} if est.focal_scale is None else {"focal_scale": est.focal_scale}
    np.savez(path, R=est.R, t=est.t, intrinsics=est.intrinsics, valid=est.valid, **zoom,
             points=est.points if est.points is not None else np.zeros((0, 3)),
             meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8))


def _load_camera(path: Path) -> CameraEstimate:
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(z["meta"].tobytes())
        return CameraEstimate(R=z["R"], t=z["t"], intrinsics=z["intrinsics"], valid=z["valid"], start=meta["start"],
                              image_size=tuple(meta["image_size"]), static=meta["static"],
                              focal_source=meta["focal_source"], keyframes=meta["keyframes"], points=z["points"],
                              scale=meta["scale"], scale_source=meta["scale_source"],
                              gravity_aligned=meta["gravity_aligned"], warnings=meta["warnings"], stats=meta["stats"],
                              focal_scale=z["focal_scale"] if "focal_scale" in z.files else None)


def _save_body(body: BodyTrack, path: Path) -> None:
    extra = {} if body.betas is None else {"betas": body.betas}
    meta = {"backend": body.backend, "warnings": body.warnings}
    np.savez(path, track_id=body.track_id, frames=body.frames, rotmats_cam=body.rotmats_cam,
             transl_cam=body.transl_cam, rest_joints=body.rest_joints, confidence=body.confidence,
             meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8), **extra)


def _paper_files(options: ReconstructOptions) -> dict:
    """The model files of the stages that run the paper backend; one clear error naming every
    missing file and its source, before any stage runs."""
    from .depth.backends import DEPTH_MODELS

    camera, body = options.stage_backend("camera") == "paper", options.stage_backend("body") == "paper"
    people = options.stage_backend("people") == "paper"
    if not (camera or body or people):
        return {}
    root = _models_root(options)
    files = {"vimo": root / "vimo_checkpoint.pth.tar", "smpl": root / "smpl" / "SMPL_NEUTRAL.pkl", "depth": None,
             "droid": root / "droid.pth", **{name: root / file for name, file in PAPER_PEOPLE_FILES.items()}}
    missing = []
    if people:
        sources = {"vitdet": "detectron2's ViTDet COCO zoo", "sam": "Segment Anything's ViT-H release",
                   "deva": "DEVA's release v1.0"}
        missing += [f"{name}'s weights at {files[name]} ({sources[name]})" for name in PAPER_PEOPLE_FILES
                    if not files[name].is_file()]
    if camera and not files["droid"].is_file():
        missing.append(f"DROID-SLAM's weights at {files['droid']} (TRAM release data/pretrain/droid.pth)")
    if body and not files["vimo"].is_file():
        missing.append(f"VIMO's checkpoint at {files['vimo']} (TRAM release data/pretrain/vimo_checkpoint.pth.tar)")
    if options.backend == "paper" and options.depth_model != "none":
        if options.depth_model not in DEPTH_MODELS:
            raise ValueError(f"unknown depth model {options.depth_model!r} "
                             f"(available: {', '.join(DEPTH_MODELS)}, none)")
        spec = DEPTH_MODELS[options.depth_model]
        files["depth"] = root / spec.filename
        if not files["depth"].is_file():
            missing.append(f"the {spec.name} depth model at {files['depth']} ({spec.source}); "
                           "or --depth-model none for the scale from the person")
    if not files["smpl"].is_file():
        files["smpl"] = None      # the checkpoint's own SMPL buffers are used, where it has them
        if body and not missing:
            from .body.paper import has_smpl_buffers

            if not has_smpl_buffers(files["vimo"]):
                missing.append(f"the SMPL model at {root / 'smpl' / 'SMPL_NEUTRAL.pkl'} (SMPL website, registration "
                               f"required): {files['vimo'].name} carries no SMPL buffers")
    if missing:
        raise ValueError("--backend paper needs " + "; and ".join(missing) + ". `tram models` lists every file")
    return files


def cpu_has_fast_bf16(cpuinfo: str | None = None) -> bool:
    """Whether this CPU computes bf16 natively (AVX512-BF16 or AMX). Without it torch emulates bf16
    and the paper networks run 4-90x slower than in fp32 (benchmarks/bench_paper_speed.py, AVX2).
    Unknown (no /proc/cpuinfo) counts as fast: nothing to warn about."""
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text()
        except OSError:
            return True
    flags = set(cpuinfo.split())
    return bool(flags & {"avx512_bf16", "amx_bf16"}) or "flags" not in cpuinfo


def _precision_warnings(options: ReconstructOptions) -> list[str]:
    if options.precision != "bf16":
        return []
    from .body.paper import resolve_device

    if resolve_device(options.device).type != "cpu" or cpu_has_fast_bf16():
        return []
    return ["--precision bf16 on a CPU without AVX512-BF16 or AMX: torch emulates bf16, which makes the paper "
            "networks several times slower than fp32 (use --precision fp32 on this machine)"]


def _models_root(options: ReconstructOptions) -> Path:
    from .models import default_models_dir

    return Path(options.models) if options.models else default_models_dir()


def _paper_people(frames, folder: Path, size: tuple, start: int, total: int, files: dict, options, reporter):
    """TRAM's detector, segmenter and tracker (--people-backend paper)."""
    from .body.paper import resolve_device
    from .people.paper.stage import detect_people_paper, load_people_models

    reporter.progress("people", 0, total, "loading ViTDet, SAM and DEVA")
    models = load_people_models({name: files[name] for name in PAPER_PEOPLE_FILES},
                                device=str(resolve_device(options.device)), precision=options.precision)
    return detect_people_paper(frames, folder, size, models, start=start, reporter=reporter, total=total)


def _depth_scale(camera, source, start, end, people, options, reporter) -> None:
    """TRAM's metric scale: depth on the camera's keyframes, robustly aligned to the SLAM depth."""
    from .body.paper import resolve_device
    from .depth.backends import open_depth_backend
    from .depth.camera_scale import scale_camera_from_depth

    reporter.progress("scale", 0, 1, f"metric depth ({options.depth_model})")
    device = resolve_device(options.device)
    depth = open_depth_backend(options.depth_model, _models_root(options), device=str(device),
                               bf16=options.precision == "bf16")
    masks = [people.mask(i) for i in range(start, end)]
    scale_camera_from_depth(camera, source.frames(start, end), masks, depth)
    reporter.progress("scale", 1, 1, f"scale {camera.scale:.3f}")


def _vimo_body(source, start, end, track, camera, model, smpl, options, reporter):
    """VIMO on one track's boxes; the video is read again per track (frames are never all held)."""
    from .body.paper import estimate_body

    first = track.start + int(np.flatnonzero(track.detected)[0])
    return estimate_body(source.frames(first, end), track, camera.intrinsics, model, smpl,
                         precision=options.precision, reporter=reporter, focal_scale=_track_focal_scale(camera, track))


def _load_body(path: Path) -> BodyTrack:
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(z["meta"].tobytes()) if "meta" in z.files else {}
        return BodyTrack(int(z["track_id"]), z["frames"], z["rotmats_cam"], z["transl_cam"], z["rest_joints"],
                         z["confidence"], betas=z["betas"] if "betas" in z.files else None,
                         backend=meta.get("backend", "lite:skeleton-fit"), warnings=meta.get("warnings", []))


def build_blend(result_path: Path, blend_path: Path, python: str | None = None) -> None:
    """Build the .blend through the extension's batch code, in a child process with bpy."""
    cmd = [python or sys.executable, "-m", "tram_blender.batch", str(result_path), "--out", str(blend_path)]
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[1])
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=tempfile.gettempdir())
    if done.returncode != 0:
        tail = (done.stdout + done.stderr).strip().splitlines()
        raise RuntimeError(f"building {blend_path} failed: {tail[-1] if tail else done.returncode} "
                           "(the .blend output needs the bpy module: scripts/setup.sh installs it)")
