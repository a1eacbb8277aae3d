"""The world stage's scene: every body in one world with the camera, the metric scale from the people
where no depth model gave one, gravity and the floor from where their feet are planted, and each
person's feet put on the floor and held where the picture shows them planted."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np

from .. import __version__
from ..body.lite import BodyTrack
from ..camera.base import CameraEstimate
from ..camera.gravity import rotation_between
from ..contract import CameraTrack, Result, Source
from ..metrics.plausibility import LIMITS, slow_motion_warning, stature
from ..people.lite import BACKEND as PEOPLE_BACKEND
from .compose import compose_person, floor_height_from_feet, scale_person_about_camera, shift_result_vertically
from .contacts import floor_from_feet, floor_slope_along_feet, smooth_root_and_plant
from .floor import choose_up, feet_in_view, floor_of_planted_feet, scales_onto_floor
from .people_scale import scale_from_people
from .stance import planted_feet
from .upright import angle_deg, people_up

UP = np.array([0.0, 0.0, 1.0])
FEET_PLANE_SPREAD_M = 1.0     # two standard deviations of the feet across their narrow direction, to fix a tilt
SPRINTER_MPS = 10.5           # a scale cue that makes the main person faster than this (p95) is impossible
CAR_MPS = 30.0                # or that makes a filmed-by-hand camera faster than this
# A person this near the floor already is left as the body stage made them: the fitted feet's own height
# error (3-5 cm under a camera 1.5 m up) moves the factor by 2-3%. On the rendered crossings, factors
# of 1.016 and 1.023 were that noise (one moved a person the wrong way); every larger one was right.
PERSON_SCALE_TOLERANCE = 0.04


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
    feet_seen = [feet_in_view(b.joints_cam(), camera.intrinsics_at(b.frames - start), source.width, source.height)
                 for b in bodies]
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
                           focal_source=camera.focal_source, focal_scale=camera.focal_scale),
        people=people, take=video.stem, engine_version=__version__,
        backends={"video": "opencv", "people": f"lite:{PEOPLE_BACKEND}",
                  "camera": camera.stats.get("backend", "lite:colmap"),
                  "scale": _scale_backend(scale_info["source"]), "body": bodies[0].backend, "world": "lite"},
        settings={k: v for k, v in asdict(options).items() if v is not None},
        warnings=warnings,
        extra={"camera_stats": jsonable(camera.stats), "scale": jsonable(scale_info),
               "gravity": jsonable(gravity_info)},
    )
    planted = floor_of_planted_feet([(p.joints_world, p.frames, seen) for p, seen in zip(result.people, feet_seen)],
                                    fps)
    floor = planted if planted is not None else floor_height_from_feet(result.people)
    if floor is not None:  # the floor the people stand on (one floor for all) is the one the animator sees
        shift_result_vertically(result, -floor)
        result.extra["floor_shift_m"] = -floor
        _put_people_on_the_floor(result, feet_seen, fps)
    for person in result.people:
        rows = person.frames - start
        seen = (keypoints or {}).get(int(person.track_id))
        stance = None if seen is None else planted_feet(
            person, seen, result.camera.R[rows], result.camera.t[rows], result.camera.intrinsics_at(rows), fps)
        smooth_root_and_plant(person, fps, result.camera.t[rows], stance)
        slow = slow_motion_warning(person, fps, capture_given=capture_fps is not None)
        if slow:
            result.warnings.append(f"{person.name}: {slow}" if len(result.people) > 1 else slow)
    return result


def _put_people_on_the_floor(result: Result, feet_seen: list, fps: float) -> None:
    """Each skeleton whose planted feet are off the floor the people share is scaled about the camera
    onto it (tram_engine.world.floor.scales_onto_floor), where it stays a plausible person's height
    (beyond that the floor under it is more likely wrong than its size); SMPL bodies keep the size
    their betas give. Each one scaled is said in a warning."""
    start = result.source.frame_range[0]
    people = [(k, p) for k, p in enumerate(result.people) if p.body_model == "skeleton"]
    centres = [result.camera.t[p.frames - start] for _, p in people]
    factors = scales_onto_floor([(p.joints_world, p.frames, feet_seen[k]) for k, p in people], centres, fps)
    applied = {}
    for (_, person), C, factor in zip(people, centres, factors):
        if factor is not None and abs(factor - 1) > PERSON_SCALE_TOLERANCE \
                and LIMITS.height_m[0] <= factor * stature(person.rest_joints) <= LIMITS.height_m[1]:
            scale_person_about_camera(person, C, factor)
            applied[person.name] = factor
            how = "larger and farther" if factor > 1 else "smaller and nearer"
            result.warnings.append(f"{person.name}: scaled {abs(factor - 1):.0%} {how} about the camera, onto the "
                                   f"floor the others stand on (now {stature(person.rest_joints):.2f} m head to foot)")
    if applied:
        result.extra["people_put_on_floor"] = applied


def _choose_gravity(camera: CameraEstimate, people, feet_seen, R, C, fps: float):
    """The up under which the people's planted feet share one floor (tram_engine.world.floor), among
    the scene's floor plane, a plane through the feet, the camera held level and the upright people.
    Returns (the chosen fit or None, diagnostics with their warnings)."""
    candidates = [("scene floor", UP)] if camera.gravity_aligned else []
    everyone = np.concatenate([p.joints_world for p in people])
    # Feet along a line (one person walking straight) fit planes of any tilt about that line.
    plane = floor_from_feet(everyone, min_spread_m=FEET_PLANE_SPREAD_M)
    if plane is not None:
        candidates.append(("feet", plane[0]))
    level = -R[:, :, 1].mean(axis=0)               # the cameras' average up (image up)
    candidates.append(("level", level / np.linalg.norm(level)))
    if plane is None:
        slope_up = floor_slope_along_feet(everyone)
        if slope_up is not None:
            candidates.append(("feet along a line", slope_up))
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
            "feet along a line": "the slope of the floor under the people's feet, straight ahead",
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
    from ..metrics.plausibility import windowed_speed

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
    # Short of impossible, a cue that moves the person or the camera faster than the plausibility checks
    # allow gives way to one that does not (a fisheye clip's floor, bent by the lens, carried the
    # handheld camera at 6.2 m/s, the planted feet's scale at 3.7).
    plausible = [n for n in kept if implied[n][0] <= LIMITS.root_speed_p95_mps
                 and implied[n][1] <= LIMITS.camera_speed_p95_mps]
    used = (plausible or kept)[0] if kept else min(cues, key=lambda n: implied[n][0])
    out.update(source="people:floor" if used == "floor" else "people:foot-sliding", used_cue=used)
    if kept and used != kept[0]:
        first = kept[0].replace("_", " ")
        warnings.append(f"the {first} scale ({cues[kept[0]]:.3g}) would move the person at {implied[kept[0]][0]:.1f} "
                        f"m/s and the camera at {implied[kept[0]][1]:.1f} m/s: the {used.replace('_', ' ')} scale "
                        f"({cues[used]:.3g}) is used instead")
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


def _scale_backend(source: str) -> str:
    if source.startswith("depth:"):
        return "paper:" + source.split(":", 1)[1]
    return "lite:people" if source != "none" else "none"


def jsonable(value):
    return json.loads(json.dumps(value, default=lambda v: v.tolist() if hasattr(v, "tolist") else str(v)))
