"""TRAM's stride-1 window schedule, run naively (as TRAM) or with the backbone cached per frame.

A run of L >= 16 consecutive frames uses windows starting at 0 .. L-16: the first window gives
frames 0..8, each later one its position 8, the last one positions 8..15 (all 16 when L == 16).
The cached runner streams: it keeps only the features of the frames the next windows need.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable, Iterator

import torch

from .model import VIMO

SEQ_LEN = 16
CENTRE = 8


def window_schedule(length: int, seq_len: int = SEQ_LEN) -> list[tuple[int, list[int]]]:
    """(window start, window positions it emits) for a run of `length` frames; every frame once."""
    if length < seq_len:
        raise ValueError(f"a run needs at least {seq_len} frames, got {length}")
    if length == seq_len:
        return [(0, list(range(seq_len)))]
    last = length - seq_len
    plan = [(0, list(range(CENTRE + 1)))]
    plan += [(s, [CENTRE]) for s in range(1, last)]
    plan.append((last, list(range(CENTRE, seq_len))))
    return plan


def _emit(out: dict, row: int, positions: list[int], start: int) -> Iterator[tuple[int, dict]]:
    for p in positions:
        yield start + p, {k: v[row, p] for k, v in out.items()}


def run_naive(model: VIMO, crops: torch.Tensor, bbox: torch.Tensor, precision: str = "fp32"):
    """TRAM's inference: one full forward (16 backbone passes) per window. crops (L,3,S,S), bbox (L,3)."""
    results = {}
    for start, positions in window_schedule(len(crops)):
        out = model(crops[None, start:start + SEQ_LEN], bbox[None, start:start + SEQ_LEN], precision)
        results.update(_emit(out, 0, positions, start))
    return _stack(results)


def run_cached(model: VIMO, crops: Iterable[torch.Tensor], bbox: torch.Tensor, precision: str = "fp32",
               frame_batch: int = 8, window_batch: int = 8,
               on_frame: Callable[[int], None] | None = None) -> dict:
    """Same outputs as `run_naive`; the backbone sees every frame once.

    crops: an iterable of (3,S,S) crops in run order (a generator keeps memory bounded);
    bbox: (L,3). Features are computed `frame_batch` frames at a time, windows run `window_batch`
    at a time, and only the features that pending windows still need are kept.
    """
    L = len(bbox)
    pending = deque(window_schedule(L))
    kept: deque = deque()      # (frame index, feature)
    results: dict = {}
    seen = 0

    def run_ready(minimum: int) -> None:
        while True:
            ready = [w for w in list(pending)[:window_batch] if w[0] + SEQ_LEN <= seen]
            if not ready or len(ready) < minimum:
                return
            for _ in ready:
                pending.popleft()
            first = kept[0][0]
            feats = torch.stack([f for _, f in kept])
            windows = torch.stack([feats[s - first:s - first + SEQ_LEN] for s, _ in ready])
            out = model.temporal(windows, torch.stack([bbox[s:s + SEQ_LEN] for s, _ in ready]))
            for row, (start, positions) in enumerate(ready):
                results.update(_emit(out, row, positions, start))
            horizon = pending[0][0] if pending else L
            while kept and kept[0][0] < horizon:
                kept.popleft()

    batch: list = []
    for crop in crops:
        batch.append(crop)
        if len(batch) == frame_batch or seen + len(batch) == L:
            for f in model.features(torch.stack(batch), precision):
                kept.append((seen, f))
                seen += 1
            batch = []
            if on_frame:
                on_frame(seen)
            run_ready(window_batch)
    if seen != L or batch:
        raise ValueError(f"got {seen + len(batch)} crops for {L} boxes")
    run_ready(1)
    return _stack(results)


def _stack(results: dict) -> dict:
    order = sorted(results)
    return {k: torch.stack([results[i][k] for i in order]) for k in results[order[0]]}
