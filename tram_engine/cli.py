"""`tram` command line: each subcommand is a few lines over the library."""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from . import __version__


def _cmd_inspect(args) -> int:
    from .contract import format_summary, load_result, summarize

    summary = summarize(load_result(args.result))
    print(json.dumps(summary, indent=2) if args.json else format_summary(summary))
    return 0


def _cmd_eval_traj(args) -> int:
    from .metrics import absolute_trajectory_error, read_trajectory

    est = read_trajectory(args.est, args.est_format or args.format)
    gt = read_trajectory(args.gt, args.gt_format or args.format)
    by_index = (args.est_format or args.format) == "kitti" or (args.gt_format or args.format) == "kitti"
    stats = absolute_trajectory_error(est, gt, align=args.align, max_difference=args.max_diff, by_index=by_index)
    if args.json:
        print(json.dumps(stats, indent=2))
    else:
        print(f"ATE ({args.align} alignment, {stats['pairs']} pairs, scale {stats['scale']:.6f})")
        for key in ("rmse", "mean", "median", "std", "min", "max"):
            print(f"  {key:<7}{stats[key]:.6f} m")
    return 0


def _cmd_import_tram(args) -> int:
    from .contract import format_summary, save_result, summarize
    from .importers.official import import_official_folder

    fps, width, height, video = args.fps, None, None, args.video
    if video:
        from .video import probe_video

        info = probe_video(video)
        fps = fps or info.fps
        width, height = info.width, info.height
    smpl = None
    if args.smpl:
        from .body.smpl_model import load_smpl_model

        smpl = load_smpl_model(args.smpl)
    result = import_official_folder(args.folder, fps, video=video, smpl_model=smpl, width=width, height=height)
    save_result(result, args.output)
    print(format_summary(summarize(result)))
    print(f"wrote {args.output}")
    return 0


def _cmd_camera(args) -> int:
    from .camera import estimate_camera
    from .camera.inputs import find, index_folder, load_masks, parse_intrinsics, read_depth
    from .metrics.trajectory import write_tum
    from .video import open_frames

    source = open_frames(args.input, fps=args.fps, pattern=args.pattern)
    start, end = args.start, min(args.end or source.frame_count, source.frame_count)
    if not 0 <= start < end:
        raise ValueError(f"{args.input}: frame range {start}..{end} is empty (the input has {source.frame_count})")
    reporter = _reporter(args)
    for warning in source.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    frames = [img for _, img in source.frames(start, end)]
    masks = None
    if args.masks:
        mask_set = load_masks(args.masks, source.names, range(start, end), (source.width, source.height))
        masks = mask_set.masks
        for warning in mask_set.warnings:
            print(f"warning: {warning}", file=sys.stderr)
    depth = None
    if args.depth:
        table = index_folder(args.depth, (".png", ".npy"))
        depth = {}
        for i in range(start, end):
            path = find(table, source.names[i], i)
            if path:
                depth[i] = read_depth(path)
        if not depth:
            raise ValueError(f"{args.depth}: no depth file matches the frame names (e.g. {source.names[start]})")
    intrinsics = parse_intrinsics(args.intrinsics, (source.width, source.height)) if args.intrinsics else None
    weights = device = None
    if args.backend == "paper":
        from pathlib import Path

        from .body.paper import resolve_device
        from .models import default_models_dir

        weights = (Path(args.models) if args.models else default_models_dir()) / "droid.pth"
        if not weights.is_file():
            raise ValueError(f"--backend paper needs DROID-SLAM's weights at {weights} (TRAM release "
                             "data/pretrain/droid.pth)")
        device = str(resolve_device(args.device))
    est = estimate_camera(frames, masks, intrinsics=intrinsics, focal=args.focal, depth_maps=depth,
                          backend=args.backend, reporter=reporter, start=start, depth_source="depth:given",
                          weights=weights, device=device)
    fps = source.fps
    stamps = (np.arange(start, end) / fps) if fps else np.arange(start, end, dtype=np.float64)
    write_tum(args.output, stamps, est.t, est.R)
    for warning in est.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    print(f"focal {est.intrinsics[0]:.2f} px ({est.focal_source}); "
          f"{'static camera; ' if est.static else ''}scale {est.scale:.5f} ({est.scale_source}); "
          f"{int(est.valid.sum())}/{len(est.valid)} frames registered")
    print(f"wrote {args.output}")
    return 0


def _reporter(args):
    from .progress import JsonLinesReporter, NullReporter, TqdmReporter

    mode = getattr(args, "progress", "bar")
    if mode == "json":
        return JsonLinesReporter(job=args.command)
    return TqdmReporter() if mode == "bar" and sys.stderr.isatty() else NullReporter()


DEMO_SCENE = {"preset": "walk-along", "frames": 150, "width": 640, "height": 360, "seed": 0,
              "motion": "procedural-walk"}


def _demo_video() -> str:
    """The built-in demo: the procedural walk rendered as a walk-along (no data needed), cached after the first run."""
    from .synth import SynthSettings, load_ground_truth, synthesize

    print("tram reconstruct --demo: rendering the demo scene (once; cached after the first run)", file=sys.stderr)
    scene = synthesize(SynthSettings(**DEMO_SCENE), log=lambda m: print(m, file=sys.stderr))
    return str(load_ground_truth(scene).video)


def _people_choice(text: str):
    from .people.select import parse_people_choice

    try:
        return parse_people_choice(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc


def _fisheye_choice(text: str):
    """--fisheye's value: "auto" (measured) or the fisheye's focal in pixels."""
    if text == "auto":
        return text
    try:
        focal = float(text)
    except ValueError:
        focal = float("nan")
    if not focal > 0 or focal == float("inf"):
        raise argparse.ArgumentTypeError(f"{text!r}: the fisheye's focal must be a positive number of pixels, or auto")
    return focal


def _cmd_reconstruct(args) -> int:
    from pathlib import Path

    from .contract import format_summary, summarize
    from .pipeline import NoPersonError, ReconstructOptions, build_blend, reconstruct

    if args.demo == bool(args.video):
        raise ValueError("give a VIDEO or --demo (not both)")
    output = Path(args.output)
    if output.suffix not in (".npz", ".blend"):
        raise ValueError(f"{output}: the output must end in .npz (result file) or .blend (Blender scene)")
    video = _demo_video() if args.demo else args.video
    picture = args.picture or (str(output.with_suffix(".png")) if args.demo else None)
    reporter = _reporter(args)
    options = ReconstructOptions(backend=args.backend, start=args.start, end=args.end or None, focal=args.focal,
                                 fov=args.fov, lens_mm=args.lens_mm, sensor_width_mm=args.sensor_width_mm,
                                 height=args.height, capture_fps=args.capture_fps, device=args.device,
                                 precision=args.precision,
                                 depth_model=args.depth_model, camera_backend=args.camera_backend,
                                 body_backend=args.body_backend, people_backend=args.people_backend,
                                 models=args.models, cache_dir=args.cache, people=args.people,
                                 max_people=args.max_people, frames=args.frames, fisheye=args.fisheye)
    try:
        result = reconstruct(video, output, options, reporter=reporter)
    except NoPersonError as exc:
        if args.progress == "json":
            reporter.error(str(exc))
        print(f"tram reconstruct: error: {exc}", file=sys.stderr)
        return 3
    except (ValueError, OSError, RuntimeError) as exc:
        if args.progress == "json":
            reporter.error(str(exc))
        raise
    result_path = output.with_suffix(".npz")
    if output.suffix == ".blend":
        build_blend(result_path, output)
    numbers, verdict = _checks(result, result_path, options)
    if picture:
        from .pictures import contact_sheet

        contact_sheet(result, picture)
    if args.progress == "json":
        for warning in result.warnings:         # the implausible numbers among them
            reporter.warning(warning)
        reporter.done(str(result_path))
    else:
        from .metrics.plausibility import format_verdict

        print(format_summary(summarize(result)))
        print(format_verdict(numbers, verdict))
        wrote = [output] + ([result_path] if output.suffix == ".blend" else []) + ([picture] if picture else [])
        print("wrote " + " and ".join(map(str, wrote)))
    return 0


def forwarded_reconstruct_args(args) -> list[str]:
    """The `tram reconstruct` options of a `tram batch` command line that differ from their defaults."""
    parser = _add_reconstruct_options(argparse.ArgumentParser())
    flags = {a.dest: a.option_strings[0] for a in parser._actions if a.option_strings}
    forwarded = []
    for dest, default in vars(parser.parse_args([])).items():
        if getattr(args, dest) != default:
            forwarded += [flags[dest], str(getattr(args, dest))]
    return forwarded


def _cmd_batch(args) -> int:
    from pathlib import Path

    from .batch import BatchOptions, format_rows, run_batch

    if args.jobs is not None and args.jobs < 1:
        raise ValueError(f"--jobs must be at least 1, got {args.jobs}")
    inputs, ray = list(args.inputs), args.ray
    if ray not in (None, "local", "auto") and Path(ray).exists():
        inputs.insert(0, ray)       # `--ray CLIP ...`: argparse took the first input for the address
        ray = "local"
    forwarded = forwarded_reconstruct_args(args)
    paper = "paper" in (args.backend, args.camera_backend, args.body_backend, args.people_backend)
    options = BatchOptions(out=Path(args.out), reconstruct_args=forwarded, blend=args.blend, fbx=args.fbx,
                           no_retry=args.no_retry, jobs=args.jobs, ray=ray, gpu=paper and args.device != "cpu",
                           device=args.device)
    rows, code = run_batch(inputs, options)
    if args.json:
        print(json.dumps({"manifest": str(options.out / "tram-batch.json"), "exit_code": code, "clips": rows},
                         indent=2, default=str))
    else:
        print(format_rows(rows))
    return code


def _checks(result, result_path, options):
    """The real-footage checks of a fresh result, with the people stage's keypoints for reprojection."""
    from pathlib import Path

    from .bench_real import people_keypoints
    from .metrics.plausibility import evaluate

    cache = Path(options.cache_dir) if options.cache_dir else result_path.parent / f"{result_path.stem}.tram-cache"
    return evaluate(result, people_keypoints(cache))


def _cmd_bench(args) -> int:
    if args.suite == "real":
        return _bench_real(args)
    from .bench import format_table, run_suite, to_json

    stages = tuple(s.strip() for s in args.stages.split(",") if s.strip())
    paper = None
    if args.backend == "paper":
        from .bench import PaperModels
        from .models import default_models_dir

        paper = PaperModels(args.models or str(default_models_dir()), args.depth_model, args.device, args.precision)
    rows = run_suite(args.suite, stages=stages, baseline=args.baseline,
                     log=(lambda m: print(m, file=sys.stderr)), paper=paper)
    print(to_json(rows) if args.json else format_table(rows))
    return 0


def _bench_real(args) -> int:
    from .bench_real import format_table, run_bench, to_json

    if not args.data:
        raise ValueError("tram bench real needs --data DIR (a folder of videos or frame folders)")
    from .pipeline import ReconstructOptions

    def options():
        return ReconstructOptions(backend=args.backend, models=args.models, depth_model=args.depth_model,
                                  device=args.device, precision=args.precision, camera_backend=args.camera_backend,
                                  body_backend=args.body_backend, people_backend=args.people_backend,
                                  fisheye=args.fisheye)

    runs = run_bench(args.data, end=args.end or None, work=args.work, pictures=args.pictures,
                     log=lambda m: print(m, file=sys.stderr), options_factory=options)
    print(to_json(runs) if args.json else format_table(runs))
    if args.pictures:
        print(f"pictures in {args.pictures}", file=sys.stderr)
    return 0


def _cmd_models(args) -> int:
    from .models import model_status

    rows = model_status(args.models, verify=not args.no_verify)
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    for row in rows:
        state = "present" if row["present"] else ("missing" if row["required"] else "optional")
        if row.get("checksum_ok") is False:
            state = "CHECKSUM MISMATCH"
        print(f"{row['backend']:<6}{row['stage']:<8}{row['name']:<23}{state:<10}{row['path']}")
        if not row["present"]:
            print(f"{'':<37}get it from: {row['source']}")
    return 0


def _cmd_models_check(args) -> int:
    from .models.checkpoint import check_checkpoint

    report = check_checkpoint(args.file, args.model)
    if args.json:
        print(json.dumps({"ok": report.ok, "matched": report.matched, "missing": report.missing,
                          "unexpected": report.unexpected, "ignored": report.ignored,
                          "mismatched": [{"name": n, "file": list(a), "module": list(b)}
                                         for n, a, b in report.mismatched]}, indent=2))
    else:
        print(f"{args.file} as {args.model}:")
        print(report.format())
        print("OK: loads exactly as the official code loads it" if report.ok else "NOT OK: see the keys above")
    return 0 if report.ok else 1


def _cmd_doctor(args) -> int:
    import platform

    from .models import model_status

    packages = {}
    for name in ("numpy", "scipy", "cv2", "tqdm", "torch"):
        try:
            module = __import__(name)
            info = getattr(module, "__version__", "installed")
            if name == "torch":
                extra = []
                if module.cuda.is_available():
                    extra.append(f"cuda {module.version.cuda}: {module.cuda.get_device_name(0)}")
                if getattr(module.backends, "mps", None) and module.backends.mps.is_available():
                    extra.append("mps")
                info += f" ({', '.join(extra) or 'cpu only'})"
            packages[name] = info
        except ImportError:
            packages[name] = "not installed"
    report = {
        "engine_version": __version__,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "packages": packages,
        "models": model_status(args.models, verify=False),
        "commands": sorted(build_parser().tram_commands),
        "notes": [],
    }
    if "reconstruct" not in report["commands"]:
        report["notes"].append("this engine version has no video pipeline yet (`tram reconstruct`); "
                               "import results and TRAM folders instead")
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(f"tram_engine {__version__}, Python {report['python']} ({report['platform']})")
        for name, info in packages.items():
            print(f"  {name:<7}{info}")
        for row in report["models"]:
            print(f"  {row['backend']}/{row['name']}: {'present' if row['present'] else 'missing'} ({row['path']})")
        for note in report["notes"]:
            print(f"note: {note}")
    return 0


def _add_reconstruct_options(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The options of `tram reconstruct` that `tram batch` passes on to every clip."""
    p.add_argument("--frames", default="decoded", choices=("decoded", "tram"),
                   help="tram: every frame through OpenCV's JPEG at quality 95 and back, as TRAM reads its frames "
                        "(to reproduce published numbers exactly)")
    p.add_argument("--backend", default="lite", choices=("lite", "paper"),
                   help="lite: no downloads (BlazePose, COLMAP, skeleton fit); paper: TRAM's models: masked "
                        "DROID-SLAM, metric depth, VIMO (see `tram models`)")
    p.add_argument("--precision", default="fp32", choices=("fp32", "bf16", "fp16"),
                   help="paper backend: precision of the networks (bf16 on CPU, fp16/bf16 on CUDA)")
    p.add_argument("--depth-model", default="zoedepth",
                   choices=("zoedepth", "depth-anything-indoor", "depth-anything-outdoor", "none"),
                   help="paper backend: metric depth for the scale (zoedepth = TRAM's ZoeD_N; depth-anything-* = "
                        "Depth Anything V2 metric small, Apache-2.0, ~4x faster on CPU; none = scale from the person)")
    p.add_argument("--camera-backend", choices=("lite", "paper"),
                   help="override --backend for the camera stage (e.g. --backend paper --camera-backend lite: "
                        "VIMO and depth with the CPU-friendly COLMAP camera)")
    p.add_argument("--body-backend", choices=("lite", "paper"), help="override --backend for the body stage")
    p.add_argument("--people-backend", choices=("lite", "paper"),
                   help="override --backend for the people stage (paper: TRAM's ViTDet, SAM and DEVA; "
                        "needs the paper body stage)")
    p.add_argument("--start", type=int, default=0, help="first video frame (0-based)")
    p.add_argument("--end", type=int, default=0, help="end frame, exclusive; 0 = to the end")
    lens = p.add_argument_group("lens, when known (else the camera stage estimates the focal length)")
    lens.add_argument("--focal", type=float, help="focal length in pixels")
    lens.add_argument("--fov", type=float, help="horizontal field of view in degrees")
    lens.add_argument("--lens", type=float, dest="lens_mm", metavar="MM",
                      help="focal length in mm: the 35 mm equivalent (as phone specifications give it), "
                           "or the real one with --sensor-width")
    lens.add_argument("--sensor-width", type=float, dest="sensor_width_mm", metavar="MM",
                      help="with --lens: the sensor's width across the picture, in mm")
    lens.add_argument("--fisheye", nargs="?", const="auto", type=_fisheye_choice, metavar="PX",
                      help="the lens is a fisheye (action cameras): frames are undistorted first (equidistant "
                           "model, centred); PX is its focal in pixels, measured from the picture's straight "
                           "edges when not given")
    p.add_argument("--height", type=float, help="the person's height in metres, when known")
    p.add_argument("--capture-fps", type=float, metavar="FPS",
                   help="the rate the footage was filmed at, where it plays slower (slow motion: e.g. 120 for a "
                        "120 fps clip played at 30); speeds are measured on that clock, frames stay the video's")
    p.add_argument("--people", default="all", type=_people_choice, metavar="all|main|N",
                   help="who is reconstructed: every tracked person (default), the most prominent one "
                        "(size x time in view), or the N most prominent")
    p.add_argument("--max-people", type=int, default=8,
                   help="at most this many people (the most prominent; a warning says how many were left out)")
    p.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda", "mps"))
    p.add_argument("--models", help="models folder")
    return p


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tram", description="Video of a person -> metric 3D camera and SMPL motion (TRAM).")
    parser.add_argument("--version", action="version", version=f"tram {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("inspect", help="summarise a result file")
    p.add_argument("result")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=_cmd_inspect)

    p = sub.add_parser("eval-traj", help="absolute trajectory error of a camera trajectory against ground truth")
    p.add_argument("--est", required=True, help="estimated trajectory file")
    p.add_argument("--gt", required=True, help="ground-truth trajectory file")
    p.add_argument("--format", default="tum", choices=("tum", "kitti", "euroc"), help="format of both files")
    p.add_argument("--est-format", choices=("tum", "kitti", "euroc"), help="override for the estimate")
    p.add_argument("--gt-format", choices=("tum", "kitti", "euroc"), help="override for the ground truth")
    p.add_argument("--align", default="se3", choices=("se3", "sim3", "none"))
    p.add_argument("--max-diff", type=float, default=0.02, help="timestamp association tolerance, seconds")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_eval_traj)

    p = sub.add_parser("import-tram", help="convert an official TRAM results folder into a result file")
    p.add_argument("folder", help="results/<seq> folder with camera.npy and hps/")
    p.add_argument("-o", "--output", required=True, help="result file to write (.npz)")
    p.add_argument("--video", help="source video (gives fps and size)")
    p.add_argument("--fps", type=float, help="frame rate when no video is given")
    p.add_argument("--smpl", help="SMPL model file (SMPL_NEUTRAL.pkl or .npz) for exact joints")
    p.set_defaults(func=_cmd_import_tram)

    p = sub.add_parser("camera", help="camera trajectory of a video or frame folder (TUM format)")
    p.add_argument("input", help="video file or folder of frames (sorted by name)")
    p.add_argument("-o", "--output", required=True, help="trajectory file to write (TUM: t tx ty tz qx qy qz qw)")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--intrinsics", help="fx,fy,cx,cy in pixels")
    group.add_argument("--focal", type=float, help="focal length in pixels (principal point at the centre)")
    p.add_argument("--masks", help="folder of person masks: one 8-bit PNG per frame, non-zero = person")
    p.add_argument("--depth", help="folder of metric depth per frame (16-bit PNG mm, or .npy metres): metric scale")
    p.add_argument("--backend", default="lite", choices=("lite", "paper"),
                   help="lite: masked COLMAP SfM (no downloads); paper: TRAM's masked DROID-SLAM "
                        "(needs droid.pth in the models folder; GPU recommended)")
    p.add_argument("--models", help="models folder (paper backend)")
    p.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda", "mps"))
    p.add_argument("--fps", type=float, help="frame rate of a frame folder (timestamps = index / fps)")
    p.add_argument("--pattern", help="glob for frame files in a folder, e.g. '*.color.jpg'")
    p.add_argument("--start", type=int, default=0)
    p.add_argument("--end", type=int, default=0, help="exclusive; 0 = to the end")
    p.add_argument("--progress", choices=("bar", "json", "none"), default="bar")
    p.set_defaults(func=_cmd_camera)

    p = sub.add_parser("reconstruct", help="video -> metric camera and body animation (.npz result or .blend)")
    p.add_argument("video", nargs="?", help="video file or folder of frames")
    p.add_argument("--demo", action="store_true",
                   help="reconstruct the built-in demo scene (a rendered walk-along, cached after the first run) "
                        "and write a picture next to the output")
    p.add_argument("--picture", help="also write a picture: frames with the skeletons drawn, and a top view (PNG)")
    p.add_argument("-o", "--output", required=True, help="shot.npz (result file) or shot.blend (also writes shot.npz)")
    _add_reconstruct_options(p)
    p.add_argument("--cache", help="stage cache folder (default: <output>.tram-cache next to the result)")
    p.add_argument("--progress", choices=("bar", "json", "none"), default="bar")
    p.set_defaults(func=_cmd_reconstruct)

    p = sub.add_parser("batch", help="many clips: `tram reconstruct` each (local processes or Ray), resumable")
    p.add_argument("inputs", nargs="+", metavar="INPUT",
                   help="video, folder of videos / frame folders, or a list file (one path a line)")
    p.add_argument("--out", required=True, help="folder: OUT/<clip>/<clip>.npz per clip, OUT/tram-batch.json")
    p.add_argument("--jobs", type=int, help="clips at once (default: half the cores for lite, one per GPU "
                   "for paper, at most what the memory holds; with --ray: tasks in flight, default all)")
    p.add_argument("--ray", nargs="?", const="local", metavar="ADDRESS",
                   help="run the clips as Ray tasks: a local Ray without ADDRESS, `auto` or an address for a "
                        "cluster (OUT must be on a filesystem every node sees); needs `pip install ray`")
    p.add_argument("--blend", action="store_true", help="also OUT/<clip>/<clip>.blend (the extension's batch)")
    p.add_argument("--fbx", action="store_true", help="also OUT/<clip>/<clip>.fbx")
    p.add_argument("--no-retry", action="store_true", help="on a re-run, leave failed clips failed")
    p.add_argument("--json", action="store_true", help="the summary as JSON")
    _add_reconstruct_options(p)
    p.set_defaults(func=_cmd_batch)

    p = sub.add_parser("bench", help="measure the stages on rendered ground-truth scenes and real data")
    p.add_argument("suite", choices=("ci", "default", "masking", "real"),
                   help="ci: tiny scenes (CI); default: full-size scenes; masking: masked vs unmasked over seeds; "
                        "real: `tram reconstruct` on real clips (--data), judged by physics")
    p.add_argument("--data", action="append", help="real: a folder of clips (videos or frame folders); repeatable")
    p.add_argument("--end", type=int, default=0, help="real: at most this many frames per clip (0 = all)")
    p.add_argument("--pictures", help="real: write one picture per clip (skeletons through the camera, top view)")
    p.add_argument("--work", help="real: keep each clip's result and stage cache here (default: a temporary folder)")
    p.add_argument("--stages", default="camera,pipeline", help="comma-separated: camera, pipeline")
    p.add_argument("--baseline", action="store_true",
                   help="also run the camera without person masks, and the exhaustive focal search")
    p.add_argument("--backend", default="lite", choices=("lite", "paper"),
                   help="paper: also run masked DROID-SLAM + metric depth (and the paper pipeline) with the "
                        "released weights from the models folder")
    p.add_argument("--models", help="models folder (paper)")
    p.add_argument("--depth-model", default="zoedepth",
                   choices=("zoedepth", "depth-anything-indoor", "depth-anything-outdoor", "none"))
    p.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda", "mps"))
    p.add_argument("--precision", default="fp32", choices=("fp32", "bf16", "fp16"))
    for stage in ("people", "camera", "body"):
        p.add_argument(f"--{stage}-backend", choices=("lite", "paper"),
                       help=f"real: override --backend for the {stage} stage, as in `tram reconstruct`")
    p.add_argument("--fisheye", nargs="?", const="auto", type=_fisheye_choice, metavar="PX",
                   help="real: every clip was filmed through a fisheye, as in `tram reconstruct`")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_bench)

    from .synth import add_cli as add_synth_cli

    add_synth_cli(sub)

    p = sub.add_parser("models", help="list the model files each backend needs; `models check` compares a checkpoint")
    p.add_argument("--models", help="models folder (default: $TRAM_MODELS_DIR or ~/.cache/tram/models)")
    p.add_argument("--no-verify", action="store_true", help="skip checksums")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_models)
    models_sub = p.add_subparsers(dest="models_command", metavar="SUBCOMMAND")
    check = models_sub.add_parser("check", help="compare a checkpoint file's keys and shapes with our modules")
    check.add_argument("file")
    check.add_argument("--model", required=True,
                       help="vimo, droid, zoedepth, depth-anything-v2-metric-small, vitdet, sam or deva")
    check.add_argument("--json", action="store_true")
    check.set_defaults(func=_cmd_models_check)

    p = sub.add_parser("doctor", help="report the installed packages, devices and model files")
    p.add_argument("--models", help="models folder")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_doctor)
    parser.tram_commands = list(sub.choices)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("tram: cancelled", file=sys.stderr)
        return 130
    except (ValueError, OSError, RuntimeError) as exc:
        # Library errors name the file and field; show them without a traceback.
        print(f"tram {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
