"""`tram batch` on real clips: the same results as separate `tram reconstruct` runs, 2 jobs against 1,
local Ray, and a kill of the driver (SIGINT, SIGKILL) mid-way followed by a resume.

  nice -n 10 .venv/bin/python benchmarks/bench_batch.py --end 30 [--ray] [--kill] [--work DIR]

Every result is compared with its separate run array by array (and the header, less timings).
Not a test: the times depend on the machine and its load.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
CLIPS = ["videos_people/mmpose_demo.mp4", "videos_people/gvhmr_tennis.mp4",
         "videos_people_more/glamr_basketball_two_people.mp4", "videos_people/mmhuman3d_single_person_demo.mp4"]


def tram(*args) -> list[str]:
    return [sys.executable, "-m", "tram_engine", *map(str, args)]


def timed(cmd) -> tuple[float, subprocess.CompletedProcess]:
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True)
    return time.perf_counter() - t0, done


def load(path: Path):
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files if k != "header"}
        header = json.loads(bytes(z["header"]))

    def drop(value):
        return {k: drop(v) for k, v in value.items() if not k.startswith("seconds")} if isinstance(value, dict) \
            else value

    return arrays, drop(header)


def difference(a: Path, b: Path) -> str:
    """'identical' or what differs (the largest difference per array)."""
    arrays_a, header_a = load(a)
    arrays_b, header_b = load(b)
    if sorted(arrays_a) != sorted(arrays_b):
        return f"arrays differ: {sorted(set(arrays_a) ^ set(arrays_b))}"
    diffs = []
    for k in arrays_a:
        if arrays_a[k].shape != arrays_b[k].shape:
            diffs.append(f"{k} shape")
        elif not np.array_equal(arrays_a[k], arrays_b[k]):
            diffs.append(f"{k} {np.abs(arrays_a[k].astype(float) - arrays_b[k].astype(float)).max():.3g}")
    if header_a != header_b:
        diffs.append("header")
    return "identical" if not diffs else "; ".join(diffs)


def batch_rows(out: Path) -> dict:
    return json.loads((out / "tram-batch.json").read_text())["clips"]


def compare_all(out: Path, refs: dict) -> dict:
    return {name: difference(out / name / f"{name}.npz", ref) for name, ref in refs.items()}


def wait_until(predicate, limit_s=1800):
    deadline = time.monotonic() + limit_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.5)
    return False


def kill_and_resume(clips, end, work: Path, refs: dict, sig: int) -> dict:
    """Starts a 2-job batch, sends `sig` to the driver once the first clip is done, checks the
    manifest, re-runs, and reports what ran the second time."""
    out = work / f"kill-{signal.Signals(sig).name}"
    cmd = tram("batch", *clips, "--out", out, "--jobs", 2, "--end", end)
    driver = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    manifest = out / "tram-batch.json"

    def one_done():
        try:
            return any(e["state"] == "done" for e in batch_rows(out).values())
        except (OSError, ValueError):
            return False

    wait_until(one_done)
    before = {n: e["state"] for n, e in batch_rows(out).items()}
    driver.send_signal(sig)
    code = driver.wait()
    after = json.loads(manifest.read_text())["clips"]          # must parse: never half-written
    partial = sorted(str(p.relative_to(out)) for p in out.rglob("*.partial*"))
    states_after = {n: e["state"] for n, e in after.items()}
    seconds, done = timed(cmd)
    final = batch_rows(out)
    rerun = [n for n, e in final.items() if e["attempts"] > after[n]["attempts"]]
    return {"signal": signal.Signals(sig).name, "driver_exit": code, "states_at_signal": before,
            "states_after": states_after, "partial_files": partial, "rerun_exit": done.returncode,
            "rerun_seconds": round(seconds, 1), "rerun_clips": rerun,
            "done_before_rerun_again": [n for n in rerun if states_after[n] == "done"],
            "results": compare_all(out, refs)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--end", type=int, default=30)
    ap.add_argument("--work", help="keep everything here (default: a temporary folder)")
    ap.add_argument("--ray", action="store_true", help="also `tram batch --ray` (local Ray)")
    ap.add_argument("--kill", action="store_true", help="also kill the driver mid-way (SIGINT, SIGKILL) and resume")
    ap.add_argument("--skip-throughput", action="store_true")
    args = ap.parse_args()
    clips = [DATA / c for c in CLIPS]
    missing = [str(c) for c in clips if not c.is_file()]
    if missing:
        print(f"missing clips: {', '.join(missing)}", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="tram-bench-batch-") as tmp:
        work = Path(args.work) if args.work else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        report = {"end": args.end, "load_before": os.getloadavg(), "cores": os.cpu_count()}
        refs, separate = {}, {}
        for clip in clips:          # the separate runs: the reference results
            ref = work / "separate" / f"{clip.stem}.npz"
            refs[clip.stem] = ref
            if not ref.is_file():
                seconds, done = timed(tram("reconstruct", clip, "-o", ref, "--end", args.end, "--progress", "none"))
                if done.returncode != 0:
                    print(done.stderr, file=sys.stderr)
                    return 1
                separate[clip.stem] = round(seconds, 1)
        report["separate_s"] = separate
        runs = [] if args.skip_throughput else [("jobs1", ["--jobs", 1]), ("jobs2", ["--jobs", 2])]
        if args.ray:
            runs.append(("ray", ["--ray"]))
        for name, extra in runs:
            out = work / name
            seconds, done = timed(tram("batch", *clips, "--out", out, "--end", args.end, *extra))
            report[name] = {"seconds": round(seconds, 1), "exit": done.returncode, "results": compare_all(out, refs),
                            "clip_seconds": {n: e.get("seconds") for n, e in batch_rows(out).items()}}
            print(done.stdout, file=sys.stderr)
        if "jobs1" in report and "jobs2" in report:
            report["throughput_jobs2_over_jobs1"] = round(report["jobs1"]["seconds"] / report["jobs2"]["seconds"], 2)
        if args.kill:
            report["kill"] = [kill_and_resume(clips, args.end, work, refs, s) for s in (signal.SIGINT, signal.SIGKILL)]
        report["load_after"] = os.getloadavg()
        print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
