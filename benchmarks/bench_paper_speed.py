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
        [--rerun-droid]

DROID does the same work in every pass (its precision is --droid-precision, not the pass's), so only
the first pass runs it and the later passes start from its camera, before the depth scale; the table
marks those cells. --rerun-droid times DROID in every pass.

Per stage: wall seconds, CPU seconds (user + system over all the process's threads and its
children, from getrusage) and peak memory: the resident set's peak within the stage, sampled every
20 ms (CPU), or torch.cuda.max_memory_allocated (CUDA). On a machine shared with other work the wall
time is inflated; the CPU time is not (much), and an idle machine's wall time lies between CPU
seconds / threads (perfectly parallel) and CPU seconds (serial). The camera stage is also split into
DROID's phases (static-camera test, focal search, tracking, global bundle adjustment).
"""

from __future__ import annotations

import argparse
import functools
import json
import pickle
import resource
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
        self.current, self.since, self.cpu_since = None, time.perf_counter(), self._cpu_now()
        self.seconds, self.cpu, self.peak_mb, self.messages = {}, {}, {}, {}
        self.phase, self.phase_since, self.phase_cpu_since, self.phase_seconds = None, 0.0, 0.0, {}
        self._rss_peak = 0.0
        self._stop = threading.Event()
        self._lock = threading.Lock()
        threading.Thread(target=self._sample, daemon=True).start()

    @staticmethod
    def _cpu_now() -> float:
        own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime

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
        now, cpu = time.perf_counter(), self._cpu_now()
        self._close_phase(now, cpu)
        self.seconds[self.current] = self.seconds.get(self.current, 0.0) + now - self.since
        self.cpu[self.current] = self.cpu.get(self.current, 0.0) + cpu - self.cpu_since
        if self.cuda:
            peak = self.torch.cuda.max_memory_allocated() / 2 ** 20
            self.torch.cuda.reset_peak_memory_stats()
        else:
            with self._lock:
                peak, self._rss_peak = max(self._rss_peak, self._rss_mb()), self._rss_mb()
        self.peak_mb[self.current] = max(self.peak_mb.get(self.current, 0.0), peak)
        self.since, self.cpu_since = now, cpu
        # Written as each stage ends, so a run stopped part way still leaves its finished stages.
        print(f"  [{time.strftime('%H:%M:%S')}] {self.current} done: wall {self.seconds[self.current]:.1f} s, "
              f"CPU {self.cpu[self.current]:.1f} s, peak {self.peak_mb[self.current]:.0f} MiB",
              file=sys.stderr, flush=True)

    def _close_phase(self, now, cpu):
        if self.phase is not None:
            wall, used = self.phase_seconds.get(self.phase, (0.0, 0.0))
            self.phase_seconds[self.phase] = (wall + now - self.phase_since, used + cpu - self.phase_cpu_since)
        self.phase, self.phase_since, self.phase_cpu_since = None, now, cpu

    def progress(self, stage, done, total, message=""):
        if stage != self.current:
            self._close()
            self.current, self.since, self.cpu_since = stage, time.perf_counter(), self._cpu_now()
            print(f"  [{time.strftime('%H:%M:%S')}] {stage}", file=sys.stderr, flush=True)
        if stage == "camera":       # DROID's phases, named by its messages ("focal search: 500 px" -> focal search)
            phase = message.split(":")[0].split(" (")[0]
            if phase != self.phase:
                self._close_phase(time.perf_counter(), self._cpu_now())
                self.phase = phase
                print(f"  [{time.strftime('%H:%M:%S')}] camera: {phase}", file=sys.stderr, flush=True)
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


def _share_camera(save_to: str | None, load_from: str | None):
    """The first pass keeps DROID's camera as it comes out (before the depth scale changes it); a
    later pass takes that camera instead of running DROID again."""
    import tram_engine.camera as camera_package

    real = camera_package.estimate_camera

    def estimate_camera(*args, **kwargs):
        # DROID's first progress call comes after it has loaded and read every frame: the camera
        # stage starts here, not charged to the people stage.
        kwargs["reporter"].progress("camera", 0, 1, "loading DROID and the frames")
        if load_from:
            with open(load_from, "rb") as f:
                return pickle.load(f)
        camera = real(*args, **kwargs)
        if save_to:
            with open(save_to, "wb") as f:
                pickle.dump(camera, f)
        return camera

    camera_package.estimate_camera = estimate_camera        # the pipeline imports it at the call


def run_one(args) -> dict:
    import torch

    from tram_engine.camera.droid import slam
    from tram_engine.pipeline import ReconstructOptions, reconstruct

    _force_keyframes(args.keyframe_every)
    _share_camera(args.save_camera, args.load_camera)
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
    start, end = result.source.frame_range          # --end past the video's last frame is cut to it
    return {"precision": args.precision, "droid_precision": args.droid_precision, "device": args.device,
            "threads": torch.get_num_threads(), "start": start, "end": end, "frames": end - start,
            "seconds": clock.seconds, "cpu": clock.cpu, "peak_mb": clock.peak_mb,
            "total": total, "total_cpu": sum(clock.cpu.values()), "droid_phases": clock.phase_seconds,
            "camera_reused": bool(args.load_camera),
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
    parser.add_argument("--rerun-droid", action="store_true", help="run DROID in every pass, not only the first")
    parser.add_argument("--precision", help=argparse.SUPPRESS)          # the child's single run
    parser.add_argument("--save-camera", help=argparse.SUPPRESS)
    parser.add_argument("--load-camera", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.precision:
        print("RESULT " + json.dumps(run_one(args)), flush=True)
        return
    precisions = (args.precisions or ("fp32,fp16" if args.device.startswith("cuda") else "fp32,bf16")).split(",")
    with tempfile.TemporaryDirectory() as tmp:
        models = args.models or str(build_models(Path(tmp) / "models"))
        camera_file = str(Path(tmp) / "camera.pkl")
        rows = []
        for n, precision in enumerate(precisions):
            cmd = [sys.executable, __file__, "--video", args.video, "--start", str(args.start), "--end", str(args.end),
                   "--device", args.device, "--models", models, "--keyframe-every", str(args.keyframe_every),
                   "--precision", precision, "--droid-precision", args.droid_precision] + \
                (["--focal", str(args.focal)] if args.focal else [])
            if not args.rerun_droid:
                cmd += ["--load-camera", camera_file] if n else ["--save-camera", camera_file]
            print(f"running {precision} on {args.device} ...", flush=True)
            out = subprocess.run(cmd, stdout=subprocess.PIPE, text=True)     # the child's progress goes to stderr
            lines = [ln for ln in out.stdout.splitlines() if ln.startswith("RESULT ")]
            if out.returncode or not lines:
                sys.stderr.write(out.stdout[-3000:])
                raise SystemExit(f"the {precision} run failed (exit {out.returncode})")
            rows.append(json.loads(lines[-1][len("RESULT "):]))
            print("RESULT " + json.dumps(rows[-1]), flush=True)
    print_table(rows, args)


def print_table(rows: list, args) -> None:
    first = rows[0]
    print(f"\n{Path(args.video).name}, frames {first['start']}..{first['end']} ({first['frames']}), {args.device}, "
          f"{first['threads']} threads, DROID keyframes {first['keyframes']} (forced every {args.keyframe_every}), "
          f"DROID precision {first['droid_precision']}, focal {args.focal or 'searched'}")
    columns = ("wall s", "CPU s", "CPU s/fr", "peak MiB")
    print(f"{'':<8}" + "".join(f"{r['precision']:^{9 * len(columns) + 2}}" for r in rows))
    print(f"{'stage':<8}" + "".join("  " + "".join(f"{c:>9}" for c in columns) for _ in rows))
    for stage in STAGES:
        cells = ""
        for r in rows:
            # A reused camera's cells are the first pass's, marked.
            source, mark = (first, "*") if stage == "camera" and r["camera_reused"] else (r, " ")
            wall, cpu = source["seconds"].get(stage, 0.0), source["cpu"].get(stage, 0.0)
            cells += f"  {wall:>9.1f}{cpu:>9.1f}{cpu / r['frames']:>9.2f}{source['peak_mb'].get(stage, 0):>8.0f}{mark}"
        print(f"{stage:<8}{cells}")
    print(f"{'total':<8}" + "".join(f"  {r['total']:>9.1f}{r['total_cpu']:>9.1f}{r['total_cpu'] / r['frames']:>9.2f}"
                                    f"{'':>9}" for r in rows))
    if any(r["camera_reused"] for r in rows):
        print("* the first pass's camera (DROID does the same work in every pass); totals are each pass's own")
    for r in rows:
        if r["droid_phases"] and not r["camera_reused"]:
            print(f"DROID phases, wall s / CPU s ({r['precision']}): "
                  + ", ".join(f"{name} {wall:.1f} / {cpu:.1f}" for name, (wall, cpu) in r["droid_phases"].items()))
    print(f"CPU s: user + system over all threads. Wall s is inflated where other work shares the cores; an idle "
          f"machine's wall time lies between CPU s / {first['threads']} and CPU s.")


if __name__ == "__main__":
    main()
