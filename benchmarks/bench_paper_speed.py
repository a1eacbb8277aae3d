"""Time and peak memory per stage of `tram reconstruct --backend paper` (people, DROID camera, depth
scale, VIMO body, world), once per precision, each in a fresh child process with a fresh cache.

Without --models it writes full-size checkpoints with random weights in the released layouts (VIMO
and ZoeD_N from ../shared/docs/checkpoints/, DroidNet at its default initialisation) and a synthetic
SMPL file of SMPL's size, so the first GPU run needs nothing downloaded. The timings are real, the
outputs are not. Random DROID weights cannot decide which frames move: keyframes are forced every
--keyframe-every frames (every frame in the stride-10 focal search, as a moving camera gives),
the motion filter's encoders still run on every frame. DROID runs at --droid-precision (default
auto: TRAM's fp16 autocast on CUDA, fp32 on CPU, where bf16 convolutions without AVX-512 BF16 are
several times slower, bench_droid_autocast.py). The people stage is the engine's (BlazePose), not
TRAM's detector.

    .venv/bin/python benchmarks/bench_paper_speed.py [--video CLIP] [--end 60] [--device cpu|cuda]
        [--precisions fp32,bf16] [--models DIR] [--keyframe-every 4] [--focal F] [--droid-precision auto]

Peak memory: the resident set's peak within each stage, sampled every 20 ms (CPU), and
torch.cuda.max_memory_allocated per stage (CUDA).
"""

from __future__ import annotations

import argparse
import functools
import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

DEFAULT_VIDEO = ROOT.parent / "shared" / "data" / "videos_people_more" / "glamr_pexels_walking_followcam.mp4"
STAGES = ("people", "camera", "scale", "body", "world")


def build_models(folder: Path) -> Path:
    """Full-size random checkpoints in the released layouts, and an SMPL-sized synthetic SMPL file."""
    import numpy as np
    import torch

    from helpers.checkpoints import state_dict_from_manifest, write_checkpoint
    from helpers.synthetic import synthetic_smpl_arrays, write_smpl_pkl
    from tram_engine.camera.droid.net import DroidNet

    folder.mkdir(parents=True, exist_ok=True)
    write_checkpoint(folder / "vimo_checkpoint.pth.tar", state_dict_from_manifest("vimo"), "model")
    write_checkpoint(folder / "ZoeD_M12_N.pt", state_dict_from_manifest("zoedepth_n"), "model")
    torch.manual_seed(0)
    state = {f"module.{k}": v for k, v in DroidNet().state_dict().items()}
    for head in ("update.weight.2", "update.delta.2"):        # the released file's 3-row heads
        for part in ("weight", "bias"):
            key = f"module.{head}.{part}"
            state[key] = torch.cat([state[key], state[key][:1]])
    torch.save(state, folder / "droid.pth")
    (folder / "smpl").mkdir(exist_ok=True)
    write_smpl_pkl(folder / "smpl" / "SMPL_NEUTRAL.pkl", synthetic_smpl_arrays(np.random.default_rng(0), 6890))
    return folder


class StageClock:
    """A reporter that charges wall time and peak memory to the stage of the latest progress call."""

    def __init__(self, cuda: bool):
        import torch

        self.torch, self.cuda = torch, cuda
        self.current, self.since = None, time.perf_counter()
        self.seconds, self.peak_mb, self.messages = {}, {}, {}
        self._rss_peak = 0.0
        self._stop = threading.Event()
        self._lock = threading.Lock()
        threading.Thread(target=self._sample, daemon=True).start()

    @staticmethod
    def _rss_mb() -> float:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
        return 0.0

    def _sample(self):
        while not self._stop.is_set():
            rss = self._rss_mb()
            with self._lock:
                self._rss_peak = max(self._rss_peak, rss)
            time.sleep(0.02)

    def _close(self):
        if self.current is None:
            return
        now = time.perf_counter()
        self.seconds[self.current] = self.seconds.get(self.current, 0.0) + now - self.since
        if self.cuda:
            peak = self.torch.cuda.max_memory_allocated() / 2 ** 20
            self.torch.cuda.reset_peak_memory_stats()
        else:
            with self._lock:
                peak, self._rss_peak = max(self._rss_peak, self._rss_mb()), self._rss_mb()
        self.peak_mb[self.current] = max(self.peak_mb.get(self.current, 0.0), peak)
        self.since = now

    def progress(self, stage, done, total, message=""):
        if stage != self.current:
            self._close()
            self.current, self.since = stage, time.perf_counter()
            print(f"  [{time.strftime('%H:%M:%S')}] {stage}", file=sys.stderr, flush=True)
        self.messages[stage] = message

    def warning(self, message):
        pass

    def finish(self):
        self._close()
        self._stop.set()


def _force_keyframes(every: int):
    from tram_engine.camera.droid import slam

    real = slam.DroidSLAM.motion_filter

    def motion_filter(self, t, image, cells):
        step = 1 if not self.opt.upsample else every       # upsample off: the focal search's short runs
        if self.count == 0 or t % step == 0:
            thresh, self.opt.filter_thresh = self.opt.filter_thresh, -1.0
            try:
                return real(self, t, image, cells)
            finally:
                self.opt.filter_thresh = thresh
        self.encode(image)
        return False

    slam.DroidSLAM.motion_filter = motion_filter


def run_one(args) -> dict:
    import torch

    from tram_engine.camera.droid import slam
    from tram_engine.pipeline import ReconstructOptions, reconstruct

    _force_keyframes(args.keyframe_every)
    slam.SlamOptions = functools.partial(slam.SlamOptions, precision=args.droid_precision)
    cuda = args.device.startswith("cuda")
    clock = StageClock(cuda)
    with tempfile.TemporaryDirectory() as tmp:
        options = ReconstructOptions(backend="paper", models=args.models, device=args.device, precision=args.precision,
                                     start=args.start, end=args.end, focal=args.focal, cache_dir=str(Path(tmp) / "c"))
        t0 = time.perf_counter()
        result = reconstruct(args.video, Path(tmp) / "shot.npz", options, reporter=clock)
        total = time.perf_counter() - t0
    clock.finish()
    stats = result.extra.get("camera_stats", {})
    return {"precision": args.precision, "droid_precision": args.droid_precision, "device": args.device,
            "threads": torch.get_num_threads(),
            "frames": args.end - args.start, "seconds": clock.seconds, "peak_mb": clock.peak_mb, "total": total,
            "keyframes": stats.get("keyframes"), "people": len(result.people),
            "scale_source": result.camera.scale_source}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--video", default=str(DEFAULT_VIDEO))
    parser.add_argument("--start", type=int, default=0)
    parser.add_argument("--end", type=int, default=60)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--precisions", default=None, help="comma-separated; default fp32,bf16 (CPU) or fp32,fp16")
    parser.add_argument("--models", default=None, help="a models folder (default: random full-size checkpoints)")
    parser.add_argument("--keyframe-every", type=int, default=4)
    parser.add_argument("--focal", type=float, default=None, help="known focal: skips DROID's focal search")
    parser.add_argument("--droid-precision", default="auto", help="auto (fp16 on CUDA, fp32 on CPU), fp32, fp16, bf16")
    parser.add_argument("--precision", help=argparse.SUPPRESS)          # the child's single run
    args = parser.parse_args()
    if args.precision:
        print("RESULT " + json.dumps(run_one(args)), flush=True)
        return
    precisions = (args.precisions or ("fp32,fp16" if args.device.startswith("cuda") else "fp32,bf16")).split(",")
    with tempfile.TemporaryDirectory() as tmp:
        models = args.models or str(build_models(Path(tmp) / "models"))
        rows = []
        for precision in precisions:
            cmd = [sys.executable, __file__, "--video", args.video, "--start", str(args.start), "--end", str(args.end),
                   "--device", args.device, "--models", models, "--keyframe-every", str(args.keyframe_every),
                   "--precision", precision, "--droid-precision", args.droid_precision] + \
                (["--focal", str(args.focal)] if args.focal else [])
            print(f"running {precision} on {args.device} ...", flush=True)
            out = subprocess.run(cmd, stdout=subprocess.PIPE, text=True)     # the child's progress goes to stderr
            lines = [ln for ln in out.stdout.splitlines() if ln.startswith("RESULT ")]
            if out.returncode or not lines:
                sys.stderr.write(out.stdout[-3000:])
                raise SystemExit(f"the {precision} run failed (exit {out.returncode})")
            rows.append(json.loads(lines[-1][len("RESULT "):]))
    first = rows[0]
    print(f"\n{Path(args.video).name}, frames {args.start}..{args.end} ({first['frames']}), {args.device}, "
          f"{first['threads']} threads, DROID keyframes {first['keyframes']} (forced every {args.keyframe_every}), "
          f"DROID precision {first['droid_precision']}")
    print(f"{'stage':<8}" + "".join(f"{r['precision'] + ' s':>11}{'s/frame':>9}{'peak MB':>9}" for r in rows))
    for stage in STAGES:
        cells = "".join(f"{r['seconds'].get(stage, 0):>11.1f}{r['seconds'].get(stage, 0) / r['frames']:>9.2f}"
                        f"{r['peak_mb'].get(stage, 0):>9.0f}" for r in rows)
        print(f"{stage:<8}{cells}")
    print(f"{'total':<8}" + "".join(f"{r['total']:>11.1f}{r['total'] / r['frames']:>9.2f}{'':>9}" for r in rows))


if __name__ == "__main__":
    main()
