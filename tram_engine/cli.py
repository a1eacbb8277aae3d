"""`tram` command line: each subcommand is a few lines over the library."""

from __future__ import annotations

import argparse
import json
import sys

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
    from .contract.official import import_official_folder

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
    except (ValueError, OSError) as exc:
        # Library errors name the file and field; show them without a traceback.
        print(f"tram {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
