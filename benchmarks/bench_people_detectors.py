"""Person finders on the shared real clips (no ground truth; the clip READMEs list who is visible):
people found per sampled frame against the people visible, and time per frame (wall and CPU).

  finders  the whole-frame detectors of tram_engine.people.finders, each frame on its own;
  stage    the lite people stage (tracked people detected in that frame), per `detector` setting:
           it runs on every frame up to the last sampled one (it tracks), and is timed per frame.

Found = min(people found, visible) / visible, averaged over the sampled frames (a count above the
visible number is shown in the mean count, not rewarded). Not a test.

    .venv/bin/python benchmarks/bench_people_detectors.py [--frames 150 --every 5]
        [--finders movenet@256,movenet@320,movenet@640,nanodet,centernet] [--stage blazepose,movenet,movenet/3]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
FOLDERS = ("videos_people", "videos_people_more")
# People visible through the clip, from the folders' README files (None: a crowd, not counted there).
VISIBLE = {
    "gvhmr_tennis.mp4": 1, "mmhuman3d_single_person_demo.mp4": 1, "mmpose_demo.mp4": None,
    "cotracker_davis_paragliding-launch.mp4": 1, "glamr_basketball_two_people.mp4": 2,
    "glamr_pexels_walking_followcam.mp4": 1, "phalp_running_woman.mp4": 1,
    "slahmr_davis_boxing-fisheye_inputcrop.mp4": 3, "slahmr_posetrack_022691_rugby_inputcrop.mp4": None,
}
WORK_LONG_SIDE = 640


def clips():
    for folder in FOLDERS:
        yield from sorted((DATA / folder).glob("*.mp4"))


def work_frames(clip: Path, end: int):
    cap = cv2.VideoCapture(str(clip))
    for _ in range(end):
        ok, img = cap.read()
        if not ok:
            break
        scale = WORK_LONG_SIDE / max(img.shape[:2])
        yield cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA) if scale < 1 else img
    cap.release()


def score(counts: list[int], visible: int | None) -> str:
    mean = float(np.mean(counts)) if counts else 0.0
    if not visible:
        return f"{'-':>5} {mean:>4.1f}"
    found = np.mean([min(c, visible) / visible for c in counts]) * 100
    return f"{found:>4.0f}% {mean:>4.1f}"


def run_finder(spec: str, frames: list) -> tuple[list[int], float, float]:
    from tram_engine.people.finders import make_finder

    name, _, size = spec.partition("@")
    finder = make_finder(name, **({"long_side": int(size)} if size else {}))
    counts, wall, cpu = [], 0.0, 0.0
    for img in frames:
        rgb = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        t, c = time.perf_counter(), time.process_time()
        counts.append(len(finder(rgb)))
        wall += time.perf_counter() - t
        cpu += time.process_time() - c
    return counts, wall / len(frames) * 1000, cpu / len(frames) * 1000


def run_stage(spec: str, clip: Path, end: int, sampled: list[int]):
    """spec: a detector setting, optionally /k for the finder every k frames (movenet/3)."""
    from tram_engine.people import detect_people

    detector, _, every = spec.partition("/")

    fps = cv2.VideoCapture(str(clip)).get(cv2.CAP_PROP_FPS) or 30.0
    frames = list(work_frames(clip, end))
    H, W = frames[0].shape[:2]
    with tempfile.TemporaryDirectory() as tmp:
        t, c = time.perf_counter(), time.process_time()
        people = detect_people(iter(frames), tmp, (W, H), total=len(frames), fps=fps, detector=detector,
                               find_every=int(every or 1))
        wall, cpu = time.perf_counter() - t, time.process_time() - c
    counts = [sum(int(tr.detected[i]) for tr in people.tracks) for i in sampled if i < len(frames)]
    return counts, wall / len(frames) * 1000, cpu / len(frames) * 1000, len(people.tracks), people.stats


def main():
    import torch

    parser = argparse.ArgumentParser()
    parser.add_argument("--frames", type=int, default=150, help="look at the first N frames of each clip")
    parser.add_argument("--every", type=int, default=5, help="count people in every k-th of them")
    parser.add_argument("--finders", default="movenet@256,movenet@320,movenet@640,nanodet,centernet")
    parser.add_argument("--stage", default="", help="lite stage detector settings, e.g. blazepose,movenet/3")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    finders = [f for f in args.finders.split(",") if f]
    stages = [s for s in args.stage.split(",") if s]
    print(f"every {args.every}th of the first {args.frames} frames at {WORK_LONG_SIDE} px; per method: "
          "found % of visible, mean count; then ms/frame wall/CPU")
    totals: dict[str, list] = {}
    for clip in clips():
        visible = VISIBLE.get(clip.name)
        frames = list(work_frames(clip, args.frames))
        sampled = list(range(0, len(frames), args.every))
        cells = []
        for spec in finders:
            counts, wall, cpu = run_finder(spec, [frames[i] for i in sampled])
            cells.append(f"{spec}: {score(counts, visible)} ({wall:.0f}/{cpu:.0f} ms)")
            totals.setdefault(spec, []).append((counts, visible, cpu))
        for detector in stages:
            counts, wall, cpu, tracks, stats = run_stage(detector, clip, len(frames), sampled)
            label = f"stage[{detector}]"
            cells.append(f"{label}: {score(counts, visible)} {tracks} tracks ({wall:.0f}/{cpu:.0f} ms)"
                         + (f" [{'; '.join(stats['warnings'])}]" if stats.get("warnings") else ""))
            totals.setdefault(label, []).append((counts, visible, cpu))
        print(f"{clip.name} (visible {visible or '?'}, {len(sampled)} frames)")
        for cell in cells:
            print("   ", cell)
    print("overall (clips with a visible count): found % of visible frames-weighted, mean CPU ms/frame")
    for method, rows in totals.items():
        fractions = [min(c, v) / v for counts, v, _ in rows if v for c in counts]
        print(f"    {method:<22} {np.mean(fractions) * 100:5.1f}%  {np.mean([r[2] for r in rows]):6.0f} ms")


if __name__ == "__main__":
    main()
