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
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from . import __version__
from .body.lite import FIT_VERSION as LITE_FIT_VERSION
from .body.lite import BodyTrack, fit_body, smpl_keypoints
from .camera.base import CameraEstimate
from .camera.gravity import rotation_between
from .camera.lens import focal_pixels
from .camera.lite import BACKEND as LITE_CAMERA_BACKEND
from .contract import CameraTrack, Result, Source, save_result
from .metrics.plausibility import slow_motion_warning
from .people import detect_people, load_people, save_people, select_people
from .people.lite import BACKEND as PEOPLE_BACKEND
from .people.lite import resolve_detector
from .people.paper.stage import BACKEND as PAPER_PEOPLE_BACKEND
from .people.paper.stage import MODEL_FILES as PAPER_PEOPLE_FILES
from .progress import NullReporter
from .video import open_frames
from .world import compose_person, floor_height_from_feet, shift_result_vertically
from .world.contacts import floor_from_feet, smooth_root_and_plant
from .world.floor import choose_up, feet_in_view, floor_of_planted_feet
from .world.stance import planted_feet
from .world.upright import angle_deg, people_up
from .world.people_scale import scale_from_people


BACKENDS = ("lite", "paper")


UP = np.array([0.0, 0.0, 1.0])
FEET_PLANE_SPREAD_M = 1.0     # two standard deviations of the feet across their narrow direction, to fix a tilt
SPRINTER_MPS = 10.5           # a scale cue that makes the main person faster than this (p95) is impossible
CAR_MPS = 30.0                # or that makes a filmed-by-hand camera faster than this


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
                                                *(("frames", options.frames),) if options.frames != "decoded" else ()))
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
    if people.stats.get("warning"):      # the person finder was not installed: BlazePose alone ran
        selection_warnings.insert(0, people.stats["warning"])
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
                body = fit_body(track, camera.intrinsics, height_m=options.height if n == 0 else None)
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
    result.warnings += precision_warnings + selection_warnings
    result.extra["people"] = {"tracked": len(people.tracks), "reconstructed": track_ids, **people.stats}
    _say_what_is_implausible(result, keypoints)
    save_result(result, result_path)
    reporter.progress("world", 1, 1, "done")
    return result


def _say_what_is_implausible(result: Result, keypoints: dict) -> None:
    """Every number the real-footage checks find implausible becomes a specific warning, unless a
    warning already covers it; the verdict goes into the result's extra."""
    from .metrics.plausibility import evaluate

    _, verdict = evaluate(result, keypoints)
    for finding in verdict.silent:
        result.warnings.append(f"implausible {finding.check} ({finding.subject}): {finding.value:.3g}, "
                               f"plausible {finding.bound}")
    result.extra["checks"] = verdict.to_dict()


def compose_world(camera: CameraEstimate, bodies: list[BodyTrack] | BodyTrack, source, video: Path, frame_range,
                  options, keypoints: dict | None = None) -> Result:
    """Every body in one world. bodies: most prominent first; the metric scale and the floor come from
    all, the scale's plausibility is judged on the first (the main person: most frames and largest).
    keypoints: track id -> the pose model's 2D keypoints (Keypoints2D), which say where feet are planted."""
    start, end = frame_range
    bodies = [bodies] if isinstance(bodies, BodyTrack) else list(bodies)
    R, C = camera.R.copy(), camera.t.copy()
    warnings = list(camera.warnings)
    capture_fps = options.capture_fps
    fps = float(capture_fps or source.fps or 30.0)      # speeds and filters run on the real world's clock
    # A camera that only turns has no path to scale.
    scaled_by_people = not camera.scale_source.startswith("depth:") and not camera.static \
        and not camera.stats.get("motion_class", "").startswith("rotation")

    def scale_camera(R, C, floor_known):
        if camera.scale_source.startswith("depth:"):
            return C, {"source": camera.scale_source, "scale": camera.scale,
                       **{k: camera.stats[k] for k in ("depth_model", "depth_size", "keyframe_scales")
                          if k in camera.stats}}, []
        if not scaled_by_people:
            return C, {"source": "none"}, []
        scale, diag, cue_warnings = _people_scale(R, C, bodies, start, fps, floor_known, options.height)
        if scale is None:
            return C, {"source": "none", **diag}, cue_warnings + [
                "the metric scale could not be found from the person: the camera path is up to scale"]
        return C * scale, {"source": "none", **diag, "scale": scale}, cue_warnings

    C_scaled, scale_info, scale_warnings = scale_camera(R, C, camera.gravity_aligned)
    people = [_person_in_world(b, R, C_scaled, start) for b in bodies]
    feet_seen = [feet_in_view(b.joints_cam(), camera.intrinsics, source.width, source.height) for b in bodies]
    chosen, gravity_info = _choose_gravity(camera, people, feet_seen, R, C_scaled, fps)
    if chosen is not None and angle_deg(chosen.up, UP) > 0.0:
        tilt = rotation_between(chosen.up, UP)
        R, C = np.einsum("ij,fjk->fik", tilt, R), C @ tilt.T
        if camera.gravity_aligned and scale_info.get("used_cue") == "floor":
            # The scene's plane was not the floor: its camera height says nothing of the scale.
            C_scaled, scale_info, scale_warnings = scale_camera(R, C, False)
        else:
            C_scaled = C_scaled @ tilt.T
        people = [_person_in_world(b, R, C_scaled, start) for b in bodies]
        if chosen.name != "level":
            warnings = [w for w in warnings if "camera is assumed level" not in w]
    warnings += scale_warnings + gravity_info.pop("warnings")
    C = C_scaled
    for b in bodies:
        warnings += [f"person_{b.track_id}: {w}" if len(bodies) > 1 else w for w in b.warnings]
    result = Result(
        source=Source(video=str(video.resolve()), fps=float(source.fps or 30.0), width=source.width,
                      height=source.height, frame_count=source.frame_count, frame_range=(start, end),
                      capture_fps=capture_fps),
        camera=CameraTrack(intrinsics=camera.intrinsics, R=R, t=C, valid=camera.valid, static=camera.static,
                           scale=float(scale_info.get("scale", 1.0)), scale_source=scale_info["source"],
                           focal_source=camera.focal_source),
        people=people, take=video.stem, engine_version=__version__,
        backends={"video": "opencv", "people": f"lite:{PEOPLE_BACKEND}",
                  "camera": camera.stats.get("backend", "lite:colmap"),
                  "scale": _scale_backend(scale_info["source"]), "body": bodies[0].backend, "world": "lite"},
        settings={k: v for k, v in asdict(options).items() if v is not None},
        warnings=warnings,
        extra={"camera_stats": _jsonable(camera.stats), "scale": _jsonable(scale_info),
               "gravity": _jsonable(gravity_info)},
    )
    planted = floor_of_planted_feet([(p.joints_world, p.frames, seen) for p, seen in zip(result.people, feet_seen)],
                                    fps)
    floor = planted if planted is not None else floor_height_from_feet(result.people)
    if floor is not None:  # the floor the people stand on (one floor for all) is the one the animator sees
        shift_result_vertically(result, -floor)
        result.extra["floor_shift_m"] = -floor
    for person in result.people:
        rows = person.frames - start
        seen = (keypoints or {}).get(int(person.track_id))
        stance = None if seen is None else planted_feet(
            person, seen, result.camera.R[rows], result.camera.t[rows], result.camera.intrinsics, fps)
        smooth_root_and_plant(person, fps, result.camera.t[rows], stance)
        slow = slow_motion_warning(person, fps, capture_given=capture_fps is not None)
        if slow:
            result.warnings.append(f"{person.name}: {slow}" if len(result.people) > 1 else slow)
    return result


def _choose_gravity(camera: CameraEstimate, people, feet_seen, R, C, fps: float):
    """The up under which the people's planted feet share one floor (tram_engine.world.floor), among
    the scene's floor plane, a plane through the feet, the camera held level and the upright people.
    Returns (the chosen fit or None, diagnostics with their warnings)."""
    candidates = [("scene floor", UP)] if camera.gravity_aligned else []
    # Feet along a line (one person walking straight) fit planes of any tilt about that line.
    plane = floor_from_feet(np.concatenate([p.joints_world for p in people]), min_spread_m=FEET_PLANE_SPREAD_M)
    if plane is not None:
        candidates.append(("feet", plane[0]))
    level = -R[:, :, 1].mean(axis=0)               # the cameras' average up (image up)
    candidates.append(("level", level / np.linalg.norm(level)))
    upright = people_up([p.joints_world for p in people])
    if upright is not None:
        candidates.append(("upright people", upright[0]))
    chosen, fits = choose_up(candidates, [(p.joints_world, p.frames, seen) for p, seen in zip(people, feet_seen)],
                             C, fps)
    info = {"candidates": [{"name": f.name, "tilt_deg": angle_deg(f.up, UP), "on_floor": f.on_floor,
                            "camera_height_m": f.camera_height, "planted": f.planted} for f in fits],
            "warnings": []}
    if chosen is None:
        if camera.static:
            info["warnings"].append("the people's feet were planted too rarely to find the floor's tilt: "
                                    "the camera is assumed level")
        return None, info
    info["used"] = chosen.name
    if chosen.name == "scene floor" or (chosen.name == "level" and not camera.gravity_aligned):
        return chosen, info      # the camera stage's own premise, and its own warning
    what = {"feet": "a plane through the people's feet", "level": "the camera held level",
            "upright people": "the upright people"}[chosen.name]
    first = fits[0]
    if camera.gravity_aligned:
        info["warnings"].append(
            f"the scene's floor plane leaves the people's planted feet off one floor ({first.on_floor:.0%} within "
            f"10 cm, camera {first.camera_height:.1f} m up): gravity is taken from {what} ({chosen.on_floor:.0%}, "
            f"camera {chosen.camera_height:.1f} m up)")
    elif chosen.name == "feet":
        info["warnings"].append("gravity and floor taken from the people's feet (no floor in the scene)")
    else:
        info["warnings"].append(f"gravity taken from {what}: {chosen.on_floor:.0%} of the planted feet on one floor, "
                                f"camera {chosen.camera_height:.1f} m up")
    return chosen, info


def _people_scale(R, C, bodies: list[BodyTrack], start: int, fps: float, floor_known: bool, height: float | None):
    """The scale from every person's cues (floor contact, planted feet), pooled; each cue is checked
    for the motion it implies for the main person (bodies[0]): a person faster than a sprinter or a
    camera faster than a car rejects it. R, C: the camera of every frame from `start`.
    Returns (scale or None, diagnostics for the result's extra, warnings)."""
    from .metrics.plausibility import windowed_speed

    views = [(R[b.frames - start], C[b.frames - start], b.joints_cam()) for b in bodies]
    _, diag = scale_from_people(views, floor_known)
    cam_R, cam_C, joints_cam = views[0]
    body = bodies[0]
    cues = {name: diag[key] for name, key in (("floor", "floor_scale"), ("planted_feet", "sliding_scale"))
            if diag.get(key)}
    frames = np.arange(len(cam_C))
    implied = {}
    for name, s in cues.items():
        root = np.einsum("mij,mj->mi", cam_R, joints_cam[:, 0]) + s * cam_C
        camera_p95 = np.nanpercentile(windowed_speed(s * cam_C, frames, fps), 95) if len(frames) > 1 else 0.0
        implied[name] = (float(np.nanpercentile(windowed_speed(root, body.frames, fps), 95)), float(camera_p95))
    rejected = {n for n, (person, moving) in implied.items() if person > SPRINTER_MPS or moving > CAR_MPS}
    kept = [n for n in ("floor", "planted_feet") if n in cues and n not in rejected]
    out = {**diag, "cues": cues, "rejected_cues": sorted(rejected)}
    warnings = [f"the {name.replace('_', ' ')} scale ({cues[name]:.3g}) is rejected: the person would run at "
                f"{implied[name][0]:.1f} m/s and the camera move at {implied[name][1]:.1f} m/s"
                for name in sorted(rejected)]
    if not cues:
        return None, out, warnings
    used = kept[0] if kept else min(cues, key=lambda n: implied[n][0])
    out.update(source="people:floor" if used == "floor" else "people:foot-sliding", used_cue=used)
    if len(kept) == 2 and abs(np.log(cues["floor"] / cues["planted_feet"])) > np.log(1.3):
        warnings.append(f"scale from the floor ({cues['floor']:.3g}) and from planted feet "
                        f"({cues['planted_feet']:.3g}) disagree by more than 30%")
    if not kept:
        warnings.append("every scale cue implies impossible motion: the least impossible is used")
    if height is None:
        warnings.append("the metric scale assumes an adult's height (the body's size comes from the pose "
                        "model): give --height for a child or an unusually tall person")
    return cues[used], out, warnings


def _person_in_world(body: BodyTrack, R: np.ndarray, C: np.ndarray, start: int):
    rows = body.frames - start
    return compose_person(body.track_id, body.frames, body.rotmats_cam, body.transl_cam, body.rest_joints,
                          R[rows], C[rows], betas=body.betas, confidence=body.confidence,
                          body_model="skeleton" if body.betas is None else "smpl", name=f"person_{body.track_id}")


def _jsonable(value):
    return json.loads(json.dumps(value, default=lambda v: v.tolist() if hasattr(v, "tolist") else str(v)))


def _save_camera(est: CameraEstimate, path: Path) -> None:
    meta = {"start": est.start, "image_size": list(est.image_size), "static": est.static,
            "focal_source": est.focal_source, "keyframes": est.keyframes, "scale": est.scale,
            "scale_source": est.scale_source, "gravity_aligned": est.gravity_aligned, "warnings": est.warnings,
            "stats": _jsonable(est.stats)}
    np.savez(path, R=est.R, t=est.t, intrinsics=est.intrinsics, valid=est.valid,
             points=est.points if est.points is not None else np.zeros((0, 3)),
             meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8))


def _load_camera(path: Path) -> CameraEstimate:
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(z["meta"].tobytes())
        return CameraEstimate(R=z["R"], t=z["t"], intrinsics=z["intrinsics"], valid=z["valid"], start=meta["start"],
                              image_size=tuple(meta["image_size"]), static=meta["static"],
                              focal_source=meta["focal_source"], keyframes=meta["keyframes"], points=z["points"],
                              scale=meta["scale"], scale_source=meta["scale_source"],
                              gravity_aligned=meta["gravity_aligned"], warnings=meta["warnings"], stats=meta["stats"])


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


def _scale_backend(source: str) -> str:
    if source.startswith("depth:"):
        return "paper:" + source.split(":", 1)[1]
    return "lite:people" if source != "none" else "none"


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
                         precision=options.precision, reporter=reporter)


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
