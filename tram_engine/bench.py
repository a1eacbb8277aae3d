"""`tram bench SUITE`: every stage measured against ground truth, in one table.

Rendered scenes (tram synth) give camera, masks, depth and body ground truth; real data in
../shared/data gives a real camera (7-Scenes) and the golden TUM trajectory. Stages:
  camera    lite camera with the true masks and focal length (ATE Sim3, rotation error); with the
            scene's true depth on keyframes (ATE-S, scale error); without a focal length (focal
            error); static detection; --baseline adds an unmasked run (what masking buys) and the
            slower focal search this one replaced (4 starts on all keyframes).
  pipeline  `tram reconstruct` (lite) on the video: human world metrics, the pipeline's own camera
            (people-based scale), wall time and frames per second per stage.
"""

from __future__ import annotations

import json
import resource
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .metrics.camera import ate, ate_s, relative_rotation_error, scale_error_percent

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"


@dataclass(frozen=True)
class Scene:
    name: str
    preset: str
    frames: int
    width: int
    height: int
    seed: int = 0


SUITES = {
    "ci": [Scene("tiny-walk", "walk-along", 48, 320, 180), Scene("tiny-static", "static", 48, 320, 180)],
    "default": [Scene("walk-along", "walk-along", 240, 640, 360), Scene("orbit", "orbit", 240, 640, 360),
                Scene("pan", "pan", 240, 640, 360), Scene("static", "static", 120, 640, 360)],
    # COLMAP's result varies from scene to scene: masked against unmasked over seeds, with a summary;
    # close-follow puts the person at about twice walk-along's share of the frame.
    "masking": [Scene(f"{preset}-s{seed}", preset, 240, 640, 360, seed)
                for preset in ("walk-along", "close-follow") for seed in range(5)],
}
REAL = {"ci": ["tum-golden"], "default": ["tum-golden", "sevenscenes"], "masking": []}
FOCAL_SEARCH = {"ci": True, "default": True, "masking": False}


class StageTimer:
    """A progress reporter that records when each stage was first and last heard from."""

    def __init__(self):
        self.spans: dict[str, list[float]] = {}

    def progress(self, stage, done, total, message=""):
        now = time.perf_counter()
        span = self.spans.setdefault(stage.split(":")[0], [now, now])
        span[1] = now

    def warning(self, message):
        pass


def _scene(scene: Scene):
    from .synth import SynthSettings, load_ground_truth, synthesize

    settings = SynthSettings(seed=scene.seed, frames=scene.frames, width=scene.width, height=scene.height,
                             preset=scene.preset)
    return load_ground_truth(synthesize(settings))


def _frames(video: Path):
    from .video import open_frames

    return [img for _, img in open_frames(video).frames()]


def _masks(gt):
    return [(m > 0).astype(np.uint8) for m in gt.masks]


@dataclass(frozen=True)
class PaperModels:
    """Where `--backend paper` finds its files, and how it runs them."""
    models: str
    depth_model: str = "zoedepth"
    device: str = "auto"
    precision: str = "fp32"


def bench_paper_camera(gt, paper: PaperModels) -> list[dict]:
    """Masked DROID-SLAM with the released weights, scaled by the depth model; the ground-truth
    depth scale of the same trajectory is the baseline row."""
    from .body.paper import resolve_device
    from .camera import estimate_camera
    from .camera.pipeline import apply_depth_scale
    from .depth.backends import open_depth_backend
    from .depth.camera_scale import scale_camera_from_depth

    device = str(resolve_device(paper.device))
    frames, masks = _frames(gt.video), _masks(gt)
    t0 = time.perf_counter()
    est = estimate_camera(frames, masks, intrinsics=gt.intrinsics, backend="paper",
                          weights=Path(paper.models) / "droid.pth", device=device)
    seconds = time.perf_counter() - t0
    row = {"stage": "camera:paper", "frames": len(frames), "seconds": seconds, "fps": len(frames) / seconds,
           "static": est.static, "registered": float(est.valid.mean())}
    rows = [row]
    if est.static:
        return rows
    row["ate_m"] = ate(est.t, gt.cam_T)["rmse"]
    row["rre_deg"] = relative_rotation_error(est.R, gt.cam_R)["mean"]
    if paper.depth_model != "none":
        import copy

        truth = copy.deepcopy(est)
        depth = open_depth_backend(paper.depth_model, paper.models, device=device, bf16=paper.precision == "bf16")
        scale_camera_from_depth(est, enumerate(frames), masks, depth)
        row.update(stage=f"camera:paper+{paper.depth_model}", ate_s_m=ate_s(est.t, gt.cam_T)["rmse"],
                   scale_error_pct=scale_error_percent(est.t, gt.cam_T))
        # apply_depth_scale looks the ground truth up at its own keyframes (every 10th frame)
        apply_depth_scale(truth, gt.depth_by_frame(), masks, "depth:ground-truth")
        rows.append({"stage": "camera:paper+gt-depth", "frames": len(frames), "ate_m": row["ate_m"],
                     "ate_s_m": ate_s(truth.t, gt.cam_T)["rmse"],
                     "scale_error_pct": scale_error_percent(truth.t, gt.cam_T)})
    return rows


def bench_camera(gt, baseline: bool, focal_search: bool = True) -> list[dict]:
    from .camera import estimate_camera, lite
    from .camera.gravity import align_to_gravity
    from .camera.lite import LiteOptions
    from .camera.pipeline import apply_depth_scale

    frames = _frames(gt.video)
    K = gt.K
    rows = []
    runs = [("masked", _masks(gt), None)]
    if baseline:
        runs += [("unmasked", None, None), ("masked-incremental", _masks(gt), LiteOptions(mapper="incremental"))]
    for label, masks, options in runs:
        t0 = time.perf_counter()
        est = estimate_camera(frames, masks, intrinsics=gt.intrinsics, lite_options=options)
        seconds = time.perf_counter() - t0
        row = {"stage": f"camera:{label}", "frames": len(frames), "seconds": seconds,
               "fps": len(frames) / seconds, "static": est.static, "mapper": est.stats.get("mapper"),
               "motion": est.stats.get("motion_class"), "registered": float(est.valid.mean()), **_step_times(est)}
        if not est.static:
            row["ate_m"] = ate(est.t, gt.cam_T)["rmse"]
            row["rre_deg"] = relative_rotation_error(est.R, gt.cam_R)["mean"]
            if label == "masked":
                apply_depth_scale(est, gt.depth_by_frame(), masks, "depth:ground-truth")
                row["ate_s_m"] = ate_s(est.t, gt.cam_T)["rmse"]
                row["scale_error_pct"] = scale_error_percent(est.t, gt.cam_T)
        rows.append(row)
    if not focal_search:
        return rows
    searches = [("camera:focal-search", None)]
    if baseline:
        searches.append(("camera:focal-search-all", LiteOptions(search_keyframes=None, search_all_starts=True)))
    for label, options in searches:
        t0 = time.perf_counter()
        est = lite.estimate(frames, _masks(gt), options=options)
        align_to_gravity(est)            # what estimate_camera adds, so both rows time the same work
        seconds = time.perf_counter() - t0
        row = {"stage": label, "frames": len(frames), "seconds": seconds, "fps": len(frames) / seconds,
               "static": est.static, "mapper": est.stats.get("mapper"), "motion": est.stats.get("motion_class"),
               **_step_times(est)}
        if not est.static:
            row["focal_error_pct"] = 100 * abs(est.intrinsics[0] / K[0, 0] - 1)
            row["ate_m"] = ate(est.t, gt.cam_T)["rmse"]
            # A rotation-dominant camera takes its focal from the homographies, with no SfM trials.
            row["focal_maps"] = len(est.stats.get("focal_trials", []))
        rows.append(row)
    return rows


def _step_times(est) -> dict:
    """Seconds per camera step, as t_<step>_s (printed under the table)."""
    names = {"seconds_prepare_select": "read+keyframes", "seconds_map": "map", "seconds_register": "register"}
    return {f"t_{names[k]}_s": v for k, v in est.stats.items() if k in names}


# The baselines the masked camera is summarised against: no masks, and the incremental mapper alone.
BASELINES = (("camera:unmasked", "unmasked"), ("camera:masked-incremental", "incremental mapper"))


def masking_summary(rows: list[dict]) -> list[dict]:
    """Per preset with several seeds: median and mean ATE of the masked camera and of each baseline
    run on the same seeds, and the ratios (baseline / masked) of those statistics; a single seed can
    go either way."""
    out = []
    presets = {}
    for r in rows:
        if r["stage"].startswith("camera:") and r.get("ate_m") is not None:
            presets.setdefault(r["preset"], {}).setdefault(r["stage"], []).append(r["ate_m"])
    for preset, runs in presets.items():
        masked = runs.get("camera:masked", [])
        for stage, label in BASELINES:
            other = runs.get(stage, [])
            if len(masked) < 2 or len(other) != len(masked):
                continue
            for stat, fn in (("median", np.median), ("mean", np.mean)):
                m, b = float(fn(masked)), float(fn(other))
                out.append({"scene": f"{preset} ({len(masked)} seeds)", "stage": f"camera {stat}: masked vs {label}",
                            "ate_m": m, "ate_baseline_m": b, "baseline_over_masked": b / m})
    return out


def bench_pipeline(gt, paper: PaperModels | None = None) -> list[dict]:
    from .metrics.human import foot_sliding, jitter, rte, w_mpjpe, wa_mpjpe
    from .pipeline import ReconstructOptions, reconstruct

    timer = StageTimer()
    options = ReconstructOptions()
    if paper is not None:
        options = ReconstructOptions(backend="paper", models=paper.models, depth_model=paper.depth_model,
                                     device=paper.device, precision=paper.precision)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        result = reconstruct(gt.video, Path(tmp) / "shot.npz", options, reporter=timer)
        seconds = time.perf_counter() - t0
    person = result.people[0]
    frames = person.frames
    gt_joints = gt.joints_world[0][frames]
    pred = np.asarray(person.joints_world, dtype=np.float64)
    row = {"stage": "pipeline" if paper is None else "pipeline:paper", "frames": result.source.num_frames,
           "seconds": seconds,
           "fps": result.source.num_frames / seconds, "detected": len(frames) / result.source.num_frames,
           "w_mpjpe100_mm": w_mpjpe(pred, gt_joints), "wa_mpjpe100_mm": wa_mpjpe(pred, gt_joints),
           "rte_pct": rte(pred, gt_joints), "jitter_km_s3": jitter(pred, fps=gt.fps),
           "foot_sliding_mm": foot_sliding(pred, gt.contacts[0][frames], up_axis=2),
           "scale_source": result.camera.scale_source, "static": result.camera.static}
    if not result.camera.static:
        row["ate_m"] = ate(result.camera.t, gt.cam_T)["rmse"]
        row["ate_s_m"] = ate_s(result.camera.t, gt.cam_T)["rmse"]
        row["scale_error_pct"] = scale_error_percent(result.camera.t, gt.cam_T)
    for stage, (a, b) in timer.spans.items():
        row[f"t_{stage}_s"] = b - a
    return [row]


def bench_real(name: str) -> list[dict]:
    from .metrics.trajectory import absolute_trajectory_error, read_trajectory

    if name == "tum-golden":
        root = SHARED / "tum_fr3_walking_xyz"
        if not root.is_dir():
            return []
        est = read_trajectory(root / "estimates_dynaslam" / "fr3_walk_xyz" / "CameraTrajectory_0.txt")
        stats = absolute_trajectory_error(est, read_trajectory(root / "groundtruth.txt"), "se3")
        return [{"stage": "eval-traj (DynaSLAM vs GT)", "ate_m": stats["rmse"], "pairs": stats["pairs"]}]
    root = SHARED / "sevenscenes_rgbd_subset" / "frames"
    if not root.is_dir():
        return []
    from .camera import estimate_camera
    from .camera.pipeline import apply_depth_scale

    frames, gt, depth = load_sevenscenes(root)
    t0 = time.perf_counter()
    est = estimate_camera(frames, intrinsics=[585, 585, 320, 240])
    seconds = time.perf_counter() - t0
    row = {"stage": "camera (sensor depth scale)", "frames": 150, "seconds": seconds, "fps": 150 / seconds,
           "ate_m": ate(est.t, gt[:, :3, 3])["rmse"]}
    apply_depth_scale(est, depth, None, "depth:sensor")
    row["ate_s_m"] = ate_s(est.t, gt[:, :3, 3])["rmse"]
    row["scale_error_pct"] = scale_error_percent(est.t, gt[:, :3, 3])
    return [row]


def load_sevenscenes(root: Path, count: int = 150):
    """The 7-Scenes subset: colour frames, 4x4 camera-to-world poses, metric depth maps by frame."""
    import cv2

    from .camera.inputs import read_depth

    frames = [cv2.imread(str(root / f"frame-{i:06d}.color.jpg")) for i in range(count)]
    poses = np.array([np.loadtxt(root / f"frame-{i:06d}.pose.txt") for i in range(count)])
    depth = {i: read_depth(root / f"frame-{i:06d}.depth.png") for i in range(count)}
    return frames, poses, depth


def run_suite(suite: str, stages=("camera", "pipeline"), baseline: bool = False, log=print,
              paper: PaperModels | None = None) -> list[dict]:
    """paper: also run the paper backends (released weights in paper.models) on every scene."""
    if suite not in SUITES:
        raise ValueError(f"unknown suite {suite!r} (choose from {', '.join(SUITES)})")
    rows = []
    for scene in SUITES[suite]:
        log(f"[bench] {scene.name}: rendering / loading the scene")
        gt = _scene(scene)
        for stage in stages:
            log(f"[bench] {scene.name}: {stage}")
            fn = {"camera": lambda: bench_camera(gt, baseline, FOCAL_SEARCH[suite]),
                  "pipeline": lambda: bench_pipeline(gt)}[stage]
            runs = [fn]
            if paper is not None:
                runs.append({"camera": lambda: bench_paper_camera(gt, paper),
                             "pipeline": lambda: bench_pipeline(gt, paper)}[stage])
            for run in runs:
                for row in run():
                    rows.append({"scene": scene.name, "preset": scene.preset, **row})
    for name in REAL[suite]:
        log(f"[bench] {name}")
        for row in bench_real(name):
            rows.append({"scene": name, **row})
    rows += masking_summary(rows)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    for row in rows:
        row.setdefault("peak_rss_mb", peak)
    return rows


COLUMNS = [("scene", "{}"), ("stage", "{}"), ("frames", "{}"), ("fps", "{:.1f}"), ("ate_m", "{:.4f}"),
           ("ate_s_m", "{:.4f}"), ("scale_error_pct", "{:.1f}"), ("rre_deg", "{:.3f}"), ("focal_error_pct", "{:.1f}"),
           ("static", "{}"), ("motion", "{}"), ("detected", "{:.2f}"), ("w_mpjpe100_mm", "{:.0f}"),
           ("wa_mpjpe100_mm", "{:.0f}"),
           ("rte_pct", "{:.2f}"), ("jitter_km_s3", "{:.1f}"), ("foot_sliding_mm", "{:.1f}"),
           ("focal_maps", "{}"), ("mapper", "{}"), ("ate_baseline_m", "{:.4f}"), ("baseline_over_masked", "{:.1f}")]


def format_table(rows: list[dict]) -> str:
    used = [(k, f) for k, f in COLUMNS if any(r.get(k) is not None for r in rows)]
    cells = [[k for k, _ in used]]
    for r in rows:
        cells.append([("-" if r.get(k) is None else f.format(r[k])) for k, f in used])
    widths = [max(len(row[i]) for row in cells) for i in range(len(used))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(row, widths)) for row in cells]
    timing = [r for r in rows if any(k.startswith("t_") for k in r)]
    for r in timing:
        parts = ", ".join(f"{k[2:-2]} {v:.1f} s" for k, v in r.items() if k.startswith("t_"))
        where = r["scene"] if r["stage"] == "pipeline" else f"{r['scene']} {r['stage']}"
        lines.append(f"time per stage ({where}): {parts}")
    if rows:
        lines.append(f"peak memory: {max(r.get('peak_rss_mb', 0) for r in rows):.0f} MB")
    return "\n".join(lines)


def to_json(rows: list[dict]) -> str:
    return json.dumps(rows, indent=2, default=lambda v: v.item() if hasattr(v, "item") else str(v))
