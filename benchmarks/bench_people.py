"""People stage speed (frames/s) at 640 px, multi-person tracker against the single-person
mp.solutions.pose stage it replaced, on the same frames in the same run.

Clips from ../shared/data: 1 person (tennis), 2 (boxing), 2 small ones (basketball), 3-6 (rugby). Not a test: the
numbers depend on the machine and its load. The CPU milliseconds per frame (every thread of the process)
depend less on the load than frames/s do: on a shared virtual machine, time stolen by its neighbours
lowers the frames/s and not the CPU time. With 2 free cores, 15 frames/s needs at most 133 CPU ms a frame.

    .venv/bin/python benchmarks/bench_people.py [--frames 60]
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
CLIPS = (("1 person", "videos_people/gvhmr_tennis.mp4"),
         ("2 people", "videos_people_more/slahmr_davis_boxing-fisheye_inputcrop.mp4"),
         ("2 small", "videos_people_more/glamr_basketball_two_people.mp4"),
         ("4 people", "videos_people_more/slahmr_posetrack_022691_rugby_inputcrop.mp4"))


def frames_at_640(path: Path, count: int) -> list[np.ndarray]:
    cap = cv2.VideoCapture(str(path))
    out = []
    while len(out) < count:
        ok, img = cap.read()
        if not ok:
            break
        s = 640 / max(img.shape[:2])
        out.append(cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_AREA))
    return out


def single_person(frames) -> float:
    """The previous stage: one pose solution track, a mask PNG per frame (set-up timed, as in multi)."""
    from tram_engine.people.bundle import import_mediapipe

    pose_module = import_mediapipe().solutions.pose
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp, pose_module.Pose(static_image_mode=False, model_complexity=1,
                                                                enable_segmentation=True) as pose:
        for k, img in enumerate(frames):
            out = pose.process(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
            mask = np.zeros(img.shape[:2], np.uint8)
            if out.segmentation_mask is not None:
                mask = (out.segmentation_mask > 0.5).astype(np.uint8) * 255
            cv2.imwrite(f"{tmp}/{k:06d}.png", mask)
        return len(frames) / (time.perf_counter() - t0)


def multi_person(frames):
    from tram_engine.people import detect_people

    H, W = frames[0].shape[:2]
    with tempfile.TemporaryDirectory() as tmp:
        t0, cpu0 = time.perf_counter(), time.process_time()
        people = detect_people(iter(frames), tmp, (W, H), fps=30.0)
        cpu_ms = (time.process_time() - cpu0) / len(frames) * 1000
        return len(frames) / (time.perf_counter() - t0), cpu_ms, people


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--frames", type=int, default=60)
    args = parser.parse_args()
    print(f"{'clip':<10} {'people':>6} {'single fps':>10} {'multi fps':>10} {'multi cpu ms':>12}  "
          "passes (full / seeded / tiles)")
    for label, rel in CLIPS:
        path = DATA / rel
        if not path.is_file():
            print(f"{label:<10} missing {path}")
            continue
        frames = frames_at_640(path, args.frames)
        fps_single = single_person(frames)
        fps_multi, cpu_ms, people = multi_person(frames)
        p = people.stats["passes"]
        print(f"{label:<10} {len(people.tracks):>6} {fps_single:>10.1f} {fps_multi:>10.1f} {cpu_ms:>12.0f}  "
              f"{p['full']} / {p['seeded']} / {p['scan']}   ({Path(rel).name}, {len(frames)} frames)")


if __name__ == "__main__":
    main()
