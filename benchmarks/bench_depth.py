"""Seconds per keyframe of full-size ZoeD_N (random weights) at TRAM's SLAM size: bf16 autocast
against float32, measured in the same run on the same images; Depth Anything V2 metric small
(the second backend) on the same keyframes for comparison.

  .venv/bin/python benchmarks/bench_depth.py [--size 584x328] [--keyframes 2] [--device cpu]

Each keyframe runs as TRAM runs it: reflect padding, the keep-aspect resize to the network size,
the horizontally flipped copy in the same batch, bicubic back, crop. Random weights time the
real network (same shapes, same work). The modes alternate keyframe by keyframe so a change in
machine load hits every mode; the load average is printed. The random weights are drawn so the
signal survives all 24 blocks (`activate`): with PyTorch's default init and timm's 1e-5 layer
scale the output is one constant and a bf16-vs-fp32 difference would say nothing. It is still
not the trained model's difference.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tram_engine.depth import depth_anything as da  # noqa: E402
from tram_engine.depth.zoedepth import ZoeConfig, ZoeDepthBackend, ZoeDepthN, net_input_size, pad_sizes  # noqa: E402


def activate(model: torch.nn.Module) -> None:
    """Weights N(0, 1/fan_in), biases N(0, 0.1^2), layer scale 0.1, position bias tables N(0, 0.5^2)."""
    with torch.no_grad():
        for name, p in model.named_parameters():
            if name.endswith(("gamma_1", "gamma_2")):
                p.fill_(0.1)
            elif name.endswith("relative_position_bias_table"):
                p.normal_(0, 0.5)
            elif p.dim() >= 2 and not name.endswith("cls_token"):
                p.normal_(0, p[0].numel() ** -0.5)
            elif p.dim() == 1 and "norm" not in name:
                p.normal_(0, 0.1)


def timed(backend, image: np.ndarray) -> tuple[float, np.ndarray]:
    if backend.device.type == "cuda":
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    depth = backend.predict(image[None])
    if backend.device.type == "cuda":
        torch.cuda.synchronize()
    return time.perf_counter() - t0, depth[0]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", default="584x328", help="SLAM image size WxH (TRAM: 584x328 for 16:9)")
    ap.add_argument("--keyframes", type=int, default=2, help="timed keyframes per mode")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--no-warmup", action="store_true")
    args = ap.parse_args(argv)
    W, H = (int(v) for v in args.size.lower().split("x"))

    torch.manual_seed(0)
    t0 = time.perf_counter()
    model = ZoeDepthN().eval()
    activate(model)
    build_s = time.perf_counter() - t0
    params = sum(p.numel() for p in model.parameters())
    ph, pw = pad_sizes(H, W)
    nh, nw = net_input_size(H + 2 * ph, W + 2 * pw, ZoeConfig())
    print(f"ZoeD_N, {params / 1e6:.1f} M parameters (random weights, built in {build_s:.1f} s) on {args.device}, "
          f"{torch.get_num_threads()} threads")
    print(f"keyframe {W}x{H} -> reflect pad to {W + 2 * pw}x{H + 2 * ph} -> network input {nw}x{nh} "
          f"({nw // 16}x{nh // 16} patches, {nw // 16 * nh // 16 + 1} tokens), batch 2 (image + flip)")

    images = np.random.default_rng(0).integers(0, 256, size=(args.keyframes, H, W, 3), dtype=np.uint8)
    dh, dw = da.net_input_size(H, W, da.DAConfig().input_size)
    print(f"Depth Anything V2 metric small: network input {dw}x{dh} ({dw // 14 * (dh // 14) + 1} tokens), batch 1")
    modes = {"fp32": ZoeDepthBackend(model, device=args.device),
             "bf16 autocast": ZoeDepthBackend(model, device=args.device, bf16=True),
             "DA-V2 metric small fp32": da.DepthAnythingBackend(da.DepthAnythingV2Metric().eval(), device=args.device)}
    print(f"load average at start: {os.getloadavg()[0]:.1f}")
    if not args.no_warmup:
        for backend in modes.values():
            backend.predict(images[:1])
    seconds = {m: [] for m in modes}
    depth = {m: [] for m in modes}
    for i, image in enumerate(images):
        for label, backend in modes.items():   # alternating: a load change hits every mode
            s, d = timed(backend, image)
            seconds[label].append(s)
            depth[label].append(d)
            print(f"  keyframe {i} {label}: {s:.2f} s", flush=True)
    print(f"load average at end: {os.getloadavg()[0]:.1f}")
    ref = np.stack(depth["fp32"])
    print(f"ZoeD_N fp32 depth over the keyframes: {ref.min():.3f} .. {ref.max():.3f} m (random weights)")

    base = float(np.median(seconds["fp32"]))
    print()
    print("| mode | s / keyframe (median) | speed vs ZoeD_N fp32 | depth vs ZoeD_N fp32 (median / max rel. diff) |")
    print("|---|---|---|---|")
    for label in modes:
        med = float(np.median(seconds[label]))
        rel = np.abs(np.stack(depth[label]) / ref - 1)
        diff = "another model" if label.startswith("DA") else f"{np.median(rel):.2e} / {rel.max():.2e}"
        print(f"| {label} | {med:.2f} | {base / med:.2f}x | {diff} |")
    peak_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    print(f"\npeak resident memory {peak_gb:.1f} GB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
