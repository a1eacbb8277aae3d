"""Time and memory of TRAM's people stage (--people-backend paper) per frame and per network: ViTDet
boxes, SAM masks, DEVA tracking, then the stage as the pipeline runs it (masks written, tracks
matched), on the first frames of a real clip.

Without --models it writes full-size checkpoints with random weights in the released layouts
(../shared/docs/checkpoints/), so the first GPU run needs nothing downloaded: the timings are real,
the boxes are not. Random ViTDet weights rarely give a box TRAM would keep; where a frame has none,
one box around the middle third of the frame stands in (counted under the table), so SAM and DEVA
always have someone to work on.

    .venv/bin/python benchmarks/bench_people_paper.py [--video CLIP] [--end 3] [--device cpu|cuda]
        [--precision fp32|bf16|fp16] [--models DIR] [--work DIR]
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

DEFAULT_VIDEO = ROOT.parent / "shared" / "data" / "videos_people_more" / "glamr_basketball_two_people.mp4"


def random_models(folder: Path) -> dict:
    """The three files in their released layouts, random weights; ViTDet as a torch file (the zoo
    pickle cannot hold small-storage tensors, and the reader takes either)."""
    from helpers.checkpoints import state_dict_from_manifest, write_checkpoint

    folder.mkdir(parents=True, exist_ok=True)
    files = {"vitdet": folder / "vitdet_random.pth", "sam": folder / "sam_vit_h_4b8939.pth",
             "deva": folder / "DEVA-propagation.pth"}
    for name, manifest, entry in (("vitdet", "vitdet_h_cascade", "model"), ("sam", "sam_vit_h", None),
                                  ("deva", "deva_propagation", None)):
        if not files[name].is_file():
            write_checkpoint(files[name], state_dict_from_manifest(manifest), entry)
    return files


class Clock:
    """Wall and CPU seconds per label, and the process's resident peak (sampled every 20 ms)."""

    def __init__(self, cuda: bool):
        import torch

        self.torch, self.cuda = torch, cuda
        self.wall, self.cpu, self.peak = {}, {}, {}
        self._rss = 0.0
        self._stop = threading.Event()
        threading.Thread(target=self._sample, daemon=True).start()

    @staticmethod
    def _rss_mb() -> float:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
        return 0.0

    def _sample(self):
        while not self._stop.is_set():
            self._rss = max(self._rss, self._rss_mb())
            time.sleep(0.02)

    def time(self, label: str, fn, *args):
        if self.cuda:
            self.torch.cuda.synchronize()
            self.torch.cuda.reset_peak_memory_stats()
        self._rss = self._rss_mb()
        usage = resource.getrusage(resource.RUSAGE_SELF)
        cpu0, t0 = usage.ru_utime + usage.ru_stime, time.perf_counter()
        out = fn(*args)
        if self.cuda:
            self.torch.cuda.synchronize()
        usage = resource.getrusage(resource.RUSAGE_SELF)
        self.wall.setdefault(label, []).append(time.perf_counter() - t0)
        self.cpu.setdefault(label, []).append(usage.ru_utime + usage.ru_stime - cpu0)
        peak = self.torch.cuda.max_memory_allocated() / 2 ** 20 if self.cuda else max(self._rss, self._rss_mb())
        self.peak[label] = max(self.peak.get(label, 0.0), peak)
        print(f"  [{time.strftime('%H:%M:%S')}] {label}: {self.wall[label][-1]:.1f} s", file=sys.stderr, flush=True)
        return out


class ProgressLines:
    """The stage's progress as the CLI streams it, one line each."""

    def progress(self, stage, done, total, message=""):
        print(f"  progress {stage} {done}/{total} {message}", file=sys.stderr, flush=True)

    def warning(self, message):
        print(f"  warning: {message}", file=sys.stderr, flush=True)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--video", default=str(DEFAULT_VIDEO))
    parser.add_argument("--end", type=int, default=3, help="frames to run")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--precision", default="fp32", choices=("fp32", "bf16", "fp16"))
    parser.add_argument("--models", help="a folder with the released files (default: random full-size ones)")
    parser.add_argument("--work", help="where random checkpoints and the stage's output go (default: temporary)")
    args = parser.parse_args(argv)

    import numpy as np
    import torch

    from tram_engine.people.paper.stage import MODEL_FILES, detect_people_paper, load_people_models
    from tram_engine.video import open_frames

    work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="bench-people-paper-"))
    files = {k: Path(args.models) / v for k, v in MODEL_FILES.items()} if args.models else random_models(work)
    clock = Clock(args.device.startswith("cuda"))
    source = open_frames(Path(args.video))
    frames = [img for _, img in source.frames(0, min(args.end, source.frame_count))]
    print(f"{Path(args.video).name}: {len(frames)} frames of {source.width}x{source.height}, {args.device}, "
          f"{args.precision}, torch threads {torch.get_num_threads()}", file=sys.stderr)

    detector, segmenter, tracker = clock.time("load", load_people_models, files, args.device, args.precision)
    stand_in = []

    class TimedDetector:
        def detect(self, rgb):
            boxes = clock.time("ViTDet", detector.detect, rgb)
            stand_in.append(not len(boxes))
            if len(boxes):
                return boxes
            H, W = rgb.shape[:2]
            return np.array([[W / 3, H / 3, 2 * W / 3, 2 * H / 3, 0.9]], np.float32)

    class TimedSegmenter:
        def segment(self, rgb, boxes):
            return clock.time("SAM", segmenter.segment, rgb, boxes)

    class TimedTracker:
        def step(self, *args):
            return clock.time("DEVA", tracker.step, *args)

        def finish(self):
            return clock.time("DEVA flush", tracker.finish)

    people = clock.time("stage", detect_people_paper, frames, work / "stage", (source.width, source.height),
                        (TimedDetector(), TimedSegmenter(), TimedTracker()), 0, ProgressLines())

    print(f"\nTRAM's people stage, {len(frames)} frames of {source.width}x{source.height}, {args.device} "
          f"{args.precision}; {'released' if args.models else 'random full-size'} weights")
    print(f"{'step':<12}{'calls':>6}{'wall s/call':>13}{'CPU s/call':>12}{'peak MiB':>10}")
    for label in clock.wall:
        n = len(clock.wall[label])
        print(f"{label:<12}{n:>6}{sum(clock.wall[label]) / n:>13.2f}{sum(clock.cpu[label]) / n:>12.2f}"
              f"{clock.peak[label]:>10.0f}")
    per_frame = clock.wall["stage"][0] / len(frames)
    print(f"stage: {per_frame:.1f} s per frame, {len(people)} tracks kept; a 3-second clip (90 frames) "
          f"at this rate: {90 * per_frame / 60:.0f} min")
    if any(stand_in):
        print(f"a stand-in box on {sum(stand_in)} of {len(frames)} frames (ViTDet kept none)")
    print(f"output: {work / 'stage'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
