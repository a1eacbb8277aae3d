"""The people stage on the shared real clips (no ground truth): people tracked, frames per track,
and the largest jump of a track's box centre between consecutive frames (% of the width; a jump of
more than 20% means an identity switch). Not a test.

    .venv/bin/python benchmarks/bench_people_real.py [--frames 150]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
FOLDERS = ("videos_people", "videos_people_more")


def largest_jump(track) -> float:
    """Largest box-centre step between consecutive detected frames, in % of the image width."""
    det = np.flatnonzero(track.detected)
    centre = 0.5 * (track.boxes[:, :2] + track.boxes[:, 2:])
    pairs = det[1:][np.diff(det) == 1]
    if len(pairs) == 0:
        return 0.0
    return float(np.linalg.norm(centre[pairs] - centre[pairs - 1], axis=1).max() / track.image_size[0] * 100)


def main():
    from tram_engine.people import detect_people
    from tram_engine.video import open_frames

    parser = argparse.ArgumentParser()
    parser.add_argument("--frames", type=int, default=150, help="first N frames of each clip")
    args = parser.parse_args()
    print(f"{'clip':<44} {'frames':>6} {'fps':>5} {'tracks':>6}  frames per track (largest jump % of width)")
    for folder in FOLDERS:
        for clip in sorted((DATA / folder).glob("*.mp4")):
            source = open_frames(clip)
            end = min(args.frames, source.frame_count)
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                people = detect_people((img for _, img in source.frames(0, end)), tmp,
                                       (source.width, source.height), total=end, fps=source.fps or 30.0)
                fps = end / (time.perf_counter() - t0)
            tracks = "  ".join(f"#{t.track_id}: {int(t.detected.sum())} ({largest_jump(t):.1f})"
                               for t in people.tracks)
            print(f"{clip.name:<44} {end:>6} {fps:>5.1f} {len(people.tracks):>6}  {tracks}")


if __name__ == "__main__":
    main()
