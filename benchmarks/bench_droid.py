"""Speed and memory of the torch DROID-SLAM pieces at TRAM's SLAM size (584x328, 1/8 grid 73x41).

Rows: the two encoders per frame, one update-operator pass over E edges, correlation for E edges
(the baseline: building the all-pairs pyramids and reading them; reading already stored ones, as
the frontend does on every pass after an edge's first; the on-the-fly lookup of the global BA and
the filler, which builds and drops a few edges' volumes at a time), and dense BA iterations over
N keyframes. Each row runs in its own child process so its peak memory
(growth of the resident set over the child's start) is its own. Random weights: the speed does not
depend on them.

    .venv/bin/python benchmarks/bench_droid.py [--device cpu|cuda|mps] [--edges 24] [--keyframes 8] [--threads N]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import resource
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

H, W = 328, 584
h, w = H // 8, W // 8


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _sync(device):
    import torch

    if device == "cuda":
        torch.cuda.synchronize()


def _timed(fn, device, repeat):
    fn()                                   # warm-up (allocator, kernels)
    _sync(device)
    t = time.perf_counter()
    for _ in range(repeat):
        fn()
    _sync(device)
    return (time.perf_counter() - t) / repeat


def _case(name, device, edges, keyframes, repeat, threads, queue):
    import torch

    if threads:
        torch.set_num_threads(threads)

    from tram_engine.camera.droid import lie
    from tram_engine.camera.droid.ba import bundle_adjust
    from tram_engine.camera.droid.corr import CorrPyramid, OnTheFlyCorr
    from tram_engine.camera.droid.net import DroidNet
    from tram_engine.camera.droid.projective import pixel_grid

    torch.manual_seed(0)
    dev = torch.device(device)
    ii = torch.arange(edges, device=dev) % keyframes
    jj = (ii + 1 + torch.arange(edges, device=dev) // keyframes) % keyframes
    with torch.no_grad():
        net = DroidNet().to(dev).eval()
        fmaps = torch.randn(keyframes, 128, h, w, device=dev)
        coords = pixel_grid(h, w, device=dev)[None].expand(edges, h, w, 2) + torch.randn(edges, h, w, 2, device=dev)
        start = _rss_mb()
        if name == "encoders":
            image = torch.rand(1, 3, H, W, device=dev) * 4 - 2
            sec = _timed(lambda: (net.fnet(image), net.cnet(image)), device, repeat)
            size, rate = "1 frame", f"{1 / sec:.2f} frames/s"
        elif name == "update":
            hidden = torch.randn(edges, 128, h, w, device=dev)
            corr = torch.randn(edges, 196, h, w, device=dev)
            motion = torch.randn(edges, 4, h, w, device=dev)
            sec = _timed(lambda: net.update(hidden, hidden, corr, motion, ii), device, repeat)
            size, rate = f"{edges} edges", f"{1 / sec:.2f} passes/s"
        elif name == "corr dense":
            def run():
                return CorrPyramid(fmaps[ii], fmaps[jj])(coords)
            sec = _timed(run, device, repeat)
            size, rate = f"{edges} edges", f"{edges / sec:.1f} edges/s"
        elif name == "corr stored lookup":
            stored = CorrPyramid(fmaps[ii], fmaps[jj])
            sec = _timed(lambda: stored(coords), device, repeat)
            size, rate = f"{edges} edges", f"{edges / sec:.1f} edges/s"
        elif name == "corr on-the-fly":
            alt = OnTheFlyCorr(fmaps)
            sec = _timed(lambda: alt(coords, ii, jj), device, repeat)
            size, rate = f"{edges} edges", f"{edges / sec:.1f} edges/s"
        elif name == "ba":
            poses = lie.exp(0.05 * torch.randn(keyframes, 6, device=dev))
            disps = 0.2 + torch.rand(keyframes, h, w, device=dev)
            K = torch.tensor([W * 0.9, W * 0.9, W / 2, H / 2], device=dev).repeat(keyframes, 1) / 8
            weight = torch.rand(edges, h, w, 2, device=dev)
            eta = torch.full((keyframes, h, w), 0.01, device=dev)
            sec = _timed(lambda: bundle_adjust(poses, disps, K, coords, weight, eta, ii, jj, t0=1, iters=1),
                         device, repeat)
            size, rate = f"{keyframes} kf, {edges} edges", f"{1 / sec:.2f} iterations/s"
        peak = _rss_mb() - start
        if device == "cuda":
            peak = torch.cuda.max_memory_allocated() / 2 ** 20
    queue.put((name, size, sec, rate, peak))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cpu")
    p.add_argument("--edges", type=int, default=24)
    p.add_argument("--keyframes", type=int, default=8)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (default: torch's choice)")
    args = p.parse_args(argv)
    import torch

    if args.threads:
        torch.set_num_threads(args.threads)
    ctx = mp.get_context("spawn")
    rows = {}
    for name in ("encoders", "update", "corr dense", "corr stored lookup", "corr on-the-fly", "ba"):
        queue = ctx.Queue()
        proc = ctx.Process(target=_case, args=(name, args.device, args.edges, args.keyframes, args.repeat,
                                                   args.threads, queue))
        proc.start()
        rows[name] = queue.get()
        proc.join()
    print(f"DROID pieces at {W}x{H} (grid {w}x{h}), device {args.device}, torch {torch.__version__}, "
          f"{torch.get_num_threads()} threads")
    mem = "peak GPU MB" if args.device == "cuda" else "peak RSS growth MB"
    print(f"| piece | size | ms | rate | {mem} |")
    print("|---|---|---|---|---|")
    for name, size, sec, rate, peak in rows.values():
        print(f"| {name} | {size} | {sec * 1000:.1f} | {rate} | {peak:.0f} |")
    dense, alt = rows["corr dense"], rows["corr on-the-fly"]
    print(f"\non-the-fly vs dense correlation (baseline, same run): time x{alt[2] / dense[2]:.2f}, "
          f"memory x{alt[4] / max(dense[4], 1.0):.3f}")
    frame = rows["encoders"][2] + rows["update"][2]
    print(f"network per new frame (encoders + one {args.edges}-edge update pass): {frame * 1000:.0f} ms "
          f"= {1 / frame:.2f} frames/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
