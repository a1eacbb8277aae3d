"""Physical plausibility of a result without ground truth (numpy only: the extension imports it).

Real footage has no ground truth, but a result can still be judged: people have human sizes and
speeds, planted feet rest on the floor, handheld cameras move like people, a phone has a phone's
field of view, and the body drawn through the camera lands on the person in the picture.

`measure(result, keypoints)` gives the numbers, `judge(numbers, warnings)` checks each against
`LIMITS`; a failing check whose subject the result already warned about is "warned", else "silent".
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from ..conventions import in_picture, project_points, world_to_camera
from ..skeleton import ABOVE_SOLE, frame_runs, template_rest_joints

SPEED_WINDOW_S = 1.0 / 6.0       # speeds over this span: per-frame depth jitter of a monocular body averages out
PLANTED_SPEED_MPS = 0.3          # a foot slower than this is planted, whatever its height
MIN_FEET_SEEN_FRAMES = 10        # the share of frames with a planted foot is judged over at least this many
HEAD_JOINT, PELVIS = 15, 0
FEET = ((7, 10), (8, 11))        # (ankle, toe), left and right
_TEMPLATE = template_rest_joints()
_TEMPLATE_STATURE_M = 1.70       # template_rest_joints()'s stature


def _sole_span(rest_joints: np.ndarray) -> float:
    """Head joint above the lowest sole, on a rest skeleton (SMPL canonical frame, Y up)."""
    sole = min(rest_joints[j, 1] - ABOVE_SOLE[j] for j in ABOVE_SOLE)
    return float(rest_joints[HEAD_JOINT, 1] - sole)


def stature(rest_joints: np.ndarray) -> float:
    """Head-to-foot height of a rest skeleton: its head-to-sole span in the template's proportion
    (the crown sits above SMPL's head joint)."""
    return _sole_span(np.asarray(rest_joints, float)) * _TEMPLATE_STATURE_M / _sole_span(_TEMPLATE)


def windowed_speed(points: np.ndarray, frames: np.ndarray, fps: float, window_s: float = SPEED_WINDOW_S):
    """(M,) speed in m/s of points (M,3) over a centred window, within runs of consecutive frames
    (NaN on a run of one frame)."""
    half = max(1, int(round(0.5 * window_s * fps)))
    speed = np.full(len(points), np.nan)
    for run in frame_runs(np.asarray(frames)):
        n = run.stop - run.start
        if n < 2:
            continue
        i = np.arange(n)
        a, b = np.maximum(i - half, 0), np.minimum(i + half, n - 1)
        seg = points[run]
        speed[run] = np.linalg.norm(seg[b] - seg[a], axis=1) * fps / (b - a)
    return speed


def _percentiles(values: np.ndarray) -> tuple[float | None, float | None]:
    values = values[np.isfinite(values)]
    if not len(values):
        return None, None
    return float(np.median(values)), float(np.percentile(values, 95))


@dataclass
class Keypoints2D:
    """A detector's 2D keypoints of one person, on SMPL joints: frames (M,), uv (M,J,2) source
    pixels, visibility (M,J) 0..1, joints (J,) the SMPL joint index of each column."""
    frames: np.ndarray
    uv: np.ndarray
    visibility: np.ndarray
    joints: tuple


def _planted_feet(joints_world: np.ndarray, frames: np.ndarray, fps: float):
    """Per frame: is the slower foot planted (by speed alone), and that foot's sole height."""
    speeds, heights = [], []
    for ankle, toe in FEET:
        speeds.append(np.fmax(windowed_speed(joints_world[:, ankle], frames, fps),
                              windowed_speed(joints_world[:, toe], frames, fps)))
        heights.append(np.minimum(joints_world[:, ankle, 2] - ABOVE_SOLE[ankle],
                                  joints_world[:, toe, 2] - ABOVE_SOLE[toe]))
    speeds, heights = np.stack(speeds, 1), np.stack(heights, 1)
    slower = np.argmin(np.where(np.isfinite(speeds), speeds, np.inf), axis=1)
    rows = np.arange(len(frames))
    planted = speeds[rows, slower] < PLANTED_SPEED_MPS
    return planted, heights[rows, slower]


WALK_CADENCE_SPM, RUN_CADENCE_SPM = 110.0, 170.0
RUN_STEP_M = 0.9                 # steps this long are running ones (a fast walk's are 0.7-0.8 m)
ANKLES = tuple(ankle for ankle, _ in FEET)
STEP_SWING_M = 0.08              # the feet pass each other by this much along the body's facing for a step


def gait(person, fps: float) -> dict:
    """Steps of a walking or running person: a step is the lead foot changing, the ankles' separation
    along the body's facing (SMPL +Z) swinging from beyond +STEP_SWING_M to beyond -STEP_SWING_M or back.
    Cadence from the median frames between steps (within runs of frames, under 3 s apart), the step
    length from the pelvis's ground travel between them. Empty without three steps."""
    joints, frames = person.joints_world, np.asarray(person.frames)
    facing = np.asarray(person.global_orient_world)[:, :, 2].copy()
    facing[:, 2] = 0.0
    facing /= np.maximum(np.linalg.norm(facing, axis=1, keepdims=True), 1e-9)
    lead = np.einsum("fi,fi->f", joints[:, ANKLES[0]] - joints[:, ANKLES[1]], facing)
    steps, gaps, travel = [], [], []
    for run in frame_runs(frames):
        side, last = 0, None
        for k in range(run.start, run.stop):
            now = 1 if lead[k] > STEP_SWING_M else -1 if lead[k] < -STEP_SWING_M else 0
            if now and now != side:
                if side:
                    steps.append(k)
                    if last is not None and frames[k] - frames[last] < 3 * fps:
                        gaps.append(frames[k] - frames[last])
                        travel.append(np.linalg.norm(joints[k, PELVIS, :2] - joints[last, PELVIS, :2]))
                    last = k
                side = now
    if len(steps) < 3 or len(gaps) < 2:
        return {}
    return {"steps": len(steps), "cadence_spm": float(60.0 * fps / np.median(gaps)),
            "step_length_m": float(np.median(travel))}


def slow_motion_warning(person, fps: float, capture_given: bool = False, limits=None) -> str | None:
    """The warning for a person whose strides come too seldom for real time, else None. fps: the clock's
    rate (the capture rate where the user gave one)."""
    limits = limits or LIMITS
    g = gait(person, fps)
    if not g or g["step_length_m"] < limits.stride_step_m or g["cadence_spm"] >= limits.slow_cadence_spm:
        return None
    pace = f"{g['cadence_spm']:.0f} steps a minute of {g['step_length_m']:.2f} m: walking is 100-130, running 150-190"
    if capture_given:
        return f"{pace}, so the footage is still slow motion at the --capture-fps given ({fps:g}): is it right?"
    # Strides this long at a real-time cadence: a run at about 170 steps a minute, else a walk at 110.
    gait_name, usual = ("a run", RUN_CADENCE_SPM) if g["step_length_m"] >= RUN_STEP_M else ("a walk", WALK_CADENCE_SPM)
    rate = fps * usual / g["cadence_spm"]
    return (f"{pace}, so the footage is probably slow motion and speeds here are on its playback clock; give "
            f"--capture-fps (the rate it was filmed at: about {rate:.0f} if this is {gait_name} at {usual:g} steps "
            "a minute) for real-time speeds")


def _reprojection(person, camera, rows: np.ndarray, keypoints: Keypoints2D) -> tuple[float | None, float | None]:
    """Median distance (px, and % of the keypoints' box height) between the body's joints drawn
    through the camera and the detector's keypoints with visibility > 0.5."""
    where = {int(f): k for k, f in enumerate(person.frames)}
    pairs = [(k, where[int(f)]) for k, f in enumerate(keypoints.frames) if int(f) in where]
    if not pairs:
        return None, None
    kp, body = np.array(pairs).T
    joints = list(keypoints.joints)
    cam_rows = rows[body]
    drawn = project_points(person.joints_world[body][:, joints], camera.R[cam_rows], camera.t[cam_rows],
                           camera.intrinsics_at(cam_rows))
    uv, vis = keypoints.uv[kp], keypoints.visibility[kp]
    seen = vis > 0.5
    if not seen.any():
        return None, None
    error = np.linalg.norm(drawn - uv, axis=-1)
    box_h = np.array([np.ptp(u[s, 1]) if s.sum() >= 2 else np.nan for u, s in zip(uv, seen)])
    frac = error / np.maximum(box_h[:, None], 1.0)
    ok = seen & np.isfinite(frac)
    return float(np.median(error[ok])), float(100 * np.median(frac[ok]))


def _feet_in_picture(person, camera, rows: np.ndarray, width: int, height: int) -> np.ndarray:
    """(M,) bool: both feet's ankle and toe joints project inside the picture (less a 2% margin)."""
    feet = world_to_camera(person.joints_world[:, [j for foot in FEET for j in foot]], camera.R[rows], camera.t[rows])
    return in_picture(feet, camera.intrinsics_at(rows), width, height, margin=0.02).all(axis=1)


def measure_person(person, result, keypoints: Keypoints2D | None = None) -> dict:
    s, camera = result.source, result.camera
    frames = np.asarray(person.frames)
    rows = frames - s.frame_range[0]
    fps = s.clock_fps
    out = {"id": int(person.track_id), "name": person.name, "frames": int(len(frames)),
           "coverage": len(frames) / max(s.num_frames, 1), "height_m": stature(person.rest_joints)}
    if len(frames) < 2:
        return out
    out["root_speed_median_mps"], out["root_speed_p95_mps"] = _percentiles(
        windowed_speed(person.joints_world[:, PELVIS], frames, fps))
    planted, sole = _planted_feet(person.joints_world, frames, fps)
    # A foot below the frame's edge was placed by the pose model's guess: its height and its
    # planting say nothing (on the rugby broadcast three players' feet were never in the picture).
    feet_seen = _feet_in_picture(person, camera, rows, s.width, s.height)
    if feet_seen.sum() >= MIN_FEET_SEEN_FRAMES:
        out["contact_share"] = float(planted[feet_seen].mean())
    out.update(gait(person, fps))
    judged = planted & feet_seen
    if judged.any():
        out["contact_foot_height_m"] = float(np.median(sole[judged]))
        out["contact_within_10cm"] = float(np.mean(np.abs(sole[judged]) <= 0.10))
    root_uv = project_points(person.joints_world[:, None, PELVIS], camera.R[rows], camera.t[rows],
                             camera.intrinsics_at(rows))[:, 0]
    consecutive = np.diff(frames) == 1
    if consecutive.any():
        jumps = np.linalg.norm(np.diff(root_uv, axis=0), axis=1)[consecutive]
        out["root_jump_pct_width"] = float(100 * np.nanmax(jumps) / s.width) if np.isfinite(jumps).any() else None
    if keypoints is not None:
        out["reprojection_px"], out["reprojection_pct_box"] = _reprojection(person, camera, rows, keypoints)
    return out


def camera_motion_class(result) -> str:
    """What the camera stage said (its stats' motion class where it has one), else static/moving."""
    stats = result.extra.get("camera_stats", {}) if isinstance(result.extra, dict) else {}
    if result.camera.static:
        return "static"
    return str(stats.get("motion_class", "moving"))


def _fov_deg(size_px: float, focal: float) -> float:
    return float(np.degrees(2 * np.arctan(0.5 * size_px / focal)))


def measured_telephoto(cam: dict, limits=None) -> bool:
    """Every focal the camera's motion fits (measure_camera's consistent range) is narrower than the
    plausible field of view: a long lens measured, not assumed."""
    limits = limits or LIMITS
    span = cam.get("fov_long_consistent_deg")
    return bool(span) and not cam.get("fov_widest_open") and span[1] < limits.fov_long_deg[0]


def measure_camera(result) -> dict:
    s, c = result.source, result.camera
    stats = result.extra.get("camera_stats", {}) if isinstance(result.extra, dict) else {}
    fps = s.clock_fps
    fx, fy = float(c.intrinsics[0]), float(c.intrinsics[1])
    forward = c.R[:, :, 2]                    # the optical axis (OpenCV z) in the world
    out = {"motion": camera_motion_class(result), "registered": float(np.mean(c.valid)),
           "path_m": float(np.linalg.norm(np.diff(c.t, axis=0), axis=1).sum()) if len(c.t) > 1 else 0.0,
           "fx": fx, "fy": fy, "fx_over_fy": fx / fy if fy else float("inf"),
           "hfov_deg": _fov_deg(s.width, fx) if fx > 0 else None,
           # the sensor's long side: a phone held upright films 31 deg across, 55 deg along
           "fov_long_deg": _fov_deg(max(s.width, s.height), fx) if fx > 0 else None,
           "height_m": float(np.median(c.t[:, 2])),
           "pitch_deg": float(np.degrees(np.median(np.arcsin(np.clip(forward[:, 2], -1, 1))))),
           "scale": float(c.scale), "scale_source": c.scale_source, "focal_source": c.focal_source}
    span, open_ends = stats.get("focal_consistent_px"), stats.get("focal_consistent_open") or (False, False)
    if span and min(span) > 0 and str(c.focal_source).startswith("estimated"):
        long_side = max(s.width, s.height)
        out["fov_long_consistent_deg"] = [_fov_deg(long_side, span[1]), _fov_deg(long_side, span[0])]
        out["fov_widest_open"] = bool(open_ends[0])     # the widest lens searched still fits
    out["speed_median_mps"], out["speed_p95_mps"] = _percentiles(
        windowed_speed(c.t, np.arange(len(c.t)), fps)) if len(c.t) > 1 else (None, None)
    cues = scale_cues(result)
    out["scale_cues"] = cues
    if len(cues) >= 2:
        values = np.array(list(cues.values()))
        out["scale_spread"] = float(values.max() / values.min())
    return out


def scale_cues(result) -> dict:
    """Every metric-scale cue the result recorded and kept (name -> scale factor)."""
    info = result.extra.get("scale", {}) if isinstance(result.extra, dict) else {}
    cues = {name: float(info[key]) for name, key in (("floor", "floor_scale"), ("planted_feet", "sliding_scale"))
            if isinstance(info.get(key), (int, float)) and info[key] > 0}
    for name, value in (info.get("cues") or {}).items():
        if isinstance(value, (int, float)) and value > 0:
            cues[name] = float(value)
    for name in info.get("rejected_cues") or ():      # rejected for the motion they imply: no vote
        cues.pop(name, None)
    if str(result.camera.scale_source).startswith("depth:"):
        cues["depth"] = float(result.camera.scale)
    return cues


def measure(result, keypoints: dict | None = None) -> dict:
    """keypoints: track id -> Keypoints2D, where the detector's keypoints are at hand."""
    keypoints = keypoints or {}
    return {"take": result.take, "frames": result.source.num_frames, "camera": measure_camera(result),
            "people": [measure_person(p, result, keypoints.get(int(p.track_id))) for p in result.people],
            "warnings": list(result.warnings)}


@dataclass(frozen=True)
class Limits:
    """The plausible ranges; the README's table of the real-footage checks mirrors these."""
    height_m: tuple = (1.25, 1.9)           # adult to child-of-10 head-to-foot height
    root_speed_p95_mps: float = 7.0         # faster than a sprinter's average
    camera_speed_p95_mps: float = 4.0       # a handheld camera carried by someone running
    fx_over_fy_tolerance: float = 0.02      # square pixels
    fov_long_deg: tuple = (35.0, 100.0)     # across the long side: phone main lenses to action cameras;
                                            # narrower where the user says so or the camera's motion measures it
    contact_within_10cm: float = 0.8        # share of planted-foot frames with the sole within 10 cm of the floor
    contact_share: float = 0.2              # walking or standing people plant a foot this often
    walking_speed_mps: float = 2.0          # above this median root speed a person runs (or flies): not judged
    slow_cadence_spm: float = 70.0          # fewer steps a minute, each a real stride, is slow motion
    stride_step_m: float = 0.45             # (a slow stroll takes 80-100 steps a minute, shorter than this)
    root_jump_pct_width: float = 20.0       # more between consecutive frames is a switch or a broken camera
    reprojection_pct_box: float = 10.0      # the body drawn through the camera lands on the person
    registered: float = 0.8                 # frames with a measured camera pose, moving cameras
    scale_spread: float = 1.3               # the scale cues agree within 30%
    camera_height_m: tuple = (0.2, 3.0)     # hand, chest or tripod height above the floor the people stand on


LIMITS = Limits()

# A failing check counts as warned when a result warning contains one of its phrases.
CHECK_WARNINGS = {
    "person_height": ("height prior", "an adult's height", "tall"),
    "root_speed": ("faster than", "person runs at"),
    "camera_speed": ("camera moves", "camera path jumps", "camera speed"),
    "square_pixels": ("fx/fy", "square pixels"),
    "field_of_view": ("field of view",),
    "feet_on_floor": ("above the floor", "off the floor"),
    "foot_contact": ("no foot contact", "feet never"),
    "root_jump": ("jump", "identity switch"),
    "reprojection": ("reprojection",),
    "registered": ("registered", "interpolated"),
    "scale_agreement": ("disagree",),
    "camera_height": ("camera height", "camera is high"),
    "cadence": ("slow motion",),
}


@dataclass
class Finding:
    check: str
    subject: str          # "camera" or a person's name
    value: float
    bound: str
    warned: bool


@dataclass
class Verdict:
    findings: list = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.findings

    @property
    def silent(self) -> list:
        return [f for f in self.findings if not f.warned]

    def names(self) -> list:
        return sorted({f.check for f in self.findings})

    def summary(self) -> str:
        if self.ok:
            return "ok"
        parts = []
        for label, group in (("silent", self.silent), ("warned", [f for f in self.findings if f.warned])):
            if group:
                parts.append(f"{label}: " + ", ".join(sorted({f.check for f in group})))
        return "FAIL (" + "; ".join(parts) + ")"

    def to_dict(self) -> dict:
        return {"ok": self.ok, "summary": self.summary(), "findings": [asdict(f) for f in self.findings]}


def _warned(check: str, warnings: list) -> bool:
    phrases = CHECK_WARNINGS[check] + (f"implausible {check}",)
    return any(phrase in text.lower() for text in warnings for phrase in phrases)


def judge(numbers: dict, limits: Limits = LIMITS) -> Verdict:
    """Checks every number of `measure` against `limits`."""
    warnings = numbers.get("warnings", [])
    verdict = Verdict()

    def check(name, subject, value, good, bound):
        if value is None or good:
            return
        verdict.findings.append(Finding(name, subject, float(value), bound, _warned(name, warnings)))

    cam = numbers["camera"]
    moving = cam["motion"] != "static"
    if moving:
        sp = cam.get("speed_p95_mps")
        check("camera_speed", "camera", sp, sp is None or sp <= limits.camera_speed_p95_mps,
              f"<= {limits.camera_speed_p95_mps} m/s")
        check("registered", "camera", cam["registered"], cam["registered"] >= limits.registered,
              f">= {limits.registered:.0%}")
    ratio = cam["fx_over_fy"]
    check("square_pixels", "camera", ratio, abs(ratio - 1) <= limits.fx_over_fy_tolerance,
          f"within {limits.fx_over_fy_tolerance:.0%} of 1")
    fov = cam.get("fov_long_deg")
    # A focal the user gave is theirs to know; a telephoto lens the camera's motion measured is one.
    if cam.get("focal_source") != "user" and not measured_telephoto(cam, limits):
        lo, hi = limits.fov_long_deg
        check("field_of_view", "camera", fov, fov is None or lo <= fov <= hi, f"{lo:g}-{hi:g} deg")
    spread = cam.get("scale_spread")
    check("scale_agreement", "camera", spread, spread is None or spread <= limits.scale_spread,
          f"<= {limits.scale_spread}x")
    if numbers["people"]:
        lo, hi = limits.camera_height_m
        h = cam["height_m"]
        check("camera_height", "camera", h, lo <= h <= hi, f"{lo:g}-{hi:g} m")
    for p in numbers["people"]:
        who = p["name"] or f"person {p['id']}"
        lo, hi = limits.height_m
        check("person_height", who, p["height_m"], lo <= p["height_m"] <= hi, f"{lo:g}-{hi:g} m")
        v = p.get("root_speed_p95_mps")
        check("root_speed", who, v, v is None or v <= limits.root_speed_p95_mps, f"<= {limits.root_speed_p95_mps} m/s")
        share, pace = p.get("contact_share"), p.get("root_speed_median_mps")
        walking = pace is not None and pace <= limits.walking_speed_mps
        check("foot_contact", who, share, share is None or not walking or share >= limits.contact_share,
              f">= {limits.contact_share:.0%} of frames")
        within = p.get("contact_within_10cm")
        check("feet_on_floor", who, within, within is None or within >= limits.contact_within_10cm,
              f">= {limits.contact_within_10cm:.0%} of planted frames within 10 cm")
        cadence, step = p.get("cadence_spm"), p.get("step_length_m")
        check("cadence", who, cadence, cadence is None or step < limits.stride_step_m
              or cadence >= limits.slow_cadence_spm,
              f">= {limits.slow_cadence_spm:g} steps/min where steps are {limits.stride_step_m:g} m or longer")
        jump = p.get("root_jump_pct_width")
        check("root_jump", who, jump, jump is None or jump <= limits.root_jump_pct_width,
              f"<= {limits.root_jump_pct_width:g}% of width")
        rep = p.get("reprojection_pct_box")
        check("reprojection", who, rep, rep is None or rep <= limits.reprojection_pct_box,
              f"<= {limits.reprojection_pct_box:g}% of box height")
    return verdict


def evaluate(result, keypoints: dict | None = None, limits: Limits = LIMITS) -> tuple[dict, Verdict]:
    numbers = measure(result, keypoints)
    return numbers, judge(numbers, limits)


def format_verdict(numbers: dict, verdict: Verdict) -> str:
    """A few lines for a person: the verdict, then each failing check with its number and bound."""
    lines = [f"checks    {verdict.summary()}"]
    for f in verdict.findings:
        lines.append(f"  {f.check:<16}{f.subject:<12}{f.value:.3g} (plausible: {f.bound})"
                     + ("  [warned]" if f.warned else ""))
    return "\n".join(lines)
