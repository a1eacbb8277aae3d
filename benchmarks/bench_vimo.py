"""VIMO speed on this machine: TRAM's naive stride-1 windows vs the per-frame cached backbone.

Full-size model (ViT-H, 692M parameters) with random weights: the timings are real, the outputs
are not meaningful. Prints seconds per output frame and the speed-up against naive fp32, plus the
bf16-vs-fp32 difference of the predicted rotations.

    .venv/bin/python benchmarks/bench_vimo.py [--frames 24] [--device cpu] [--tiny]
"""

from __future__ import annotations

import argparse
import time

import torch

from tram_engine.body.vimo import PAPER, TINY, VIMO, run_cached
from tram_engine.body.vimo.windows import SEQ_LEN


def rotation_difference_deg(a: torch.Tensor, b: torch.Tensor) -> float:
    rel = a.transpose(-1, -2) @ b
    cos = ((rel.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1)
    return float(torch.rad2deg(torch.arccos(cos)).max())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=24, help="frames in the cached run (>= 16)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--tiny", action="store_true", help="the tiny test configuration (a quick smoke run)")
    args = parser.parse_args()
    config = TINY if args.tiny else PAPER
    device = torch.device(args.device)
    torch.manual_seed(0)
    model = VIMO(config).to(device).eval()
    S = config.image_size[0]
    crops = torch.randn(args.frames, 3, S, S, device=device)
    bbox = torch.randn(args.frames, 3, device=device) * 0.3
    rows = []
    outputs = {}

    def timed(name, fn, frames_out):
        if device.type == "cuda":
            torch.cuda.synchronize()
        start = time.perf_counter()
        with torch.no_grad():
            out = fn()
        if device.type == "cuda":
            torch.cuda.synchronize()
        seconds = (time.perf_counter() - start) / frames_out
        rows.append((name, seconds))
        outputs[name] = out
        print(f"  {name}: {seconds:.3f} s/frame", flush=True)

    print(f"VIMO {'tiny' if args.tiny else 'full'} on {device} ({torch.get_num_threads()} threads)", flush=True)
    # TRAM's steady state: one 16-crop forward per output frame (the first/last windows emit more).
    one_window = (crops[None, :SEQ_LEN], bbox[None, :SEQ_LEN])
    timed("naive fp32 (TRAM)", lambda: model(*one_window), 1)
    timed("naive bf16", lambda: model(*one_window, precision="bf16"), 1)
    timed("cached fp32", lambda: run_cached(model, iter(crops), bbox), args.frames)
    timed("cached bf16", lambda: run_cached(model, iter(crops), bbox, precision="bf16"), args.frames)
    base = rows[0][1]
    print("\n| variant | s / frame | speed-up vs naive fp32 |\n|---|---|---|")
    for name, seconds in rows:
        print(f"| {name} | {seconds:.3f} | {base / seconds:.1f}x |")
    a, b = outputs["cached fp32"], outputs["cached bf16"]
    pose_diff = float((a["pose6d"] - b["pose6d"]).abs().max())
    print(f"\nbf16 vs fp32 (cached): max rotation difference {rotation_difference_deg(a['rotmat'], b['rotmat']):.3f} "
          f"deg, max |pose6d| difference {pose_diff:.2e} (random weights: indicative only)")
    with torch.no_grad():
        f32 = model.features(crops[:4])
        b16 = model.features(crops[:4], precision="bf16")
    print(f"backbone features bf16 vs fp32: relative L2 error {float((b16 - f32).norm() / f32.norm()):.2e}")

if __name__ == "__main__":
    main()
