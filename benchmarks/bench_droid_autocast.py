"""DROID's update operator under autocast against fp32: seconds per pass and the drift of its outputs.

E edges at TRAM's 1/8 SLAM grid (41 x 73), a DroidNet at its default (random) initialisation, the
same inputs for every precision. The hidden state is fed back for --iters passes, as the frontend
does, so the drift shows how the reduced precision accumulates: flow revision (px at 1/8), confidence,
and the hidden state, each as mean and max absolute difference from the fp32 run. Speed on CPU is
the process's CPU seconds per pass (all threads; the wall seconds are inflated on a shared machine),
on CUDA the wall seconds; the first pass is left out as warm-up.

    .venv/bin/python benchmarks/bench_droid_autocast.py [--edges 12] [--iters 4] [--device cpu] [--dtypes bf16,fp16]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tram_engine.camera.droid.net import DroidNet  # noqa: E402

DTYPES = {"bf16": torch.bfloat16, "fp16": torch.float16}


def passes(net, inputs, iters, device, dtype):
    hidden, inp, corr, motion, ii = inputs
    outs, seconds, walls = [], [], []
    with torch.no_grad():
        for _ in range(iters):
            t0, c0 = time.perf_counter(), time.process_time()
            with torch.autocast(device.type, dtype=dtype or torch.float32, enabled=dtype is not None):
                hidden, delta, weight, _, _, _ = net.update(hidden, inp, corr, motion, ii)
            if device.type == "cuda":
                torch.cuda.synchronize()
            walls.append(time.perf_counter() - t0)
            seconds.append(time.process_time() - c0 if device.type == "cpu" else walls[-1])
            hidden = hidden.to(dtype or torch.float32)        # stored as TRAM stores it
            outs.append((delta.float(), weight.float(), hidden.float()))
    return outs, seconds, walls


def mean_after_first(values: list) -> float:
    return sum(values[1:]) / max(1, len(values) - 1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--edges", type=int, default=12)
    parser.add_argument("--iters", type=int, default=4)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--dtypes", default="bf16,fp16")
    args = parser.parse_args()
    device = torch.device(args.device)
    torch.manual_seed(0)
    net = DroidNet().eval().to(device)
    E, h, w = args.edges, 41, 73
    g = torch.Generator().manual_seed(1)
    hidden = torch.tanh(torch.randn(E, 128, h, w, generator=g)).to(device)
    inp = torch.relu(torch.randn(E, 128, h, w, generator=g)).to(device)
    corr = torch.randn(E, 196, h, w, generator=g).to(device)
    motion = (2.0 * torch.randn(E, 4, h, w, generator=g)).to(device)
    ii = (torch.arange(E) // 3).to(device)                # 3 edges per source frame
    print(f"update operator, {E} edges at {h}x{w}, {args.iters} passes, {device} "
          f"({torch.get_num_threads()} threads)", flush=True)
    reference, ref_seconds, ref_walls = passes(net, (hidden, inp, corr, motion, ii), args.iters, device, None)
    fp32 = mean_after_first(ref_seconds)
    unit = "CPU s" if device.type == "cpu" else "s"
    print(f"  fp32: {fp32:.2f} {unit}/pass ({mean_after_first(ref_walls):.2f} wall s)", flush=True)
    for name in args.dtypes.split(","):
        dtype = DTYPES[name]
        try:
            state = (hidden.to(dtype), inp.to(dtype), corr, motion, ii)
            outs, seconds, walls = passes(net, state, args.iters, device, dtype)
        except RuntimeError as exc:
            print(f"  {name}: not supported here ({str(exc).splitlines()[0]})")
            continue
        speed = mean_after_first(seconds)
        print(f"  {name}: {speed:.2f} {unit}/pass ({mean_after_first(walls):.2f} wall s), "
              f"speed-up {fp32 / speed:.3f}x fp32", flush=True)
        for k, ((d, wt, hs), (d0, w0, h0)) in enumerate(zip(outs, reference)):
            print(f"    pass {k + 1}: flow |d| mean {(d - d0).abs().mean():.4f} max {(d - d0).abs().max():.3f} px "
                  f"(fp32 flow mean |{d0.abs().mean():.3f}|), confidence mean {(wt - w0).abs().mean():.4f} "
                  f"max {(wt - w0).abs().max():.3f}, hidden mean {(hs - h0).abs().mean():.4f}", flush=True)


if __name__ == "__main__":
    main()
