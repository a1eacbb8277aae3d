"""Masked DROID-SLAM: motion filter, frontend, global BA, trajectory filler (tram-facts 1.3-1.6, 5).
TRAM's camera stage around it (inputs, static test, focal search) is tram_engine.camera.droid.stage.

Keyframes hold a pose (world-to-camera), an inverse-depth map at 1/8 resolution, features,
context and the person mask at 1/8. Edges (factors) hold the update operator's hidden state, the
current flow target and confidence. TRAM's masking happens twice: person pixels are black in the
network input, and each edge's confidences are zeroed on its source keyframe's person cells
right after the update operator, before every BA.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from . import lie
from .ba import bundle_adjust
from .corr import CorrPyramid, OnTheFlyCorr
from .net import DroidNet, convex_upsample
from .projective import frame_distance, pixel_grid, reproject

SLAM_AREA = 384 * 512
MAX_KEYFRAMES = 512       # TRAM's DepthVideo buffer (slam_utils.py --buffer)


@dataclass
class SlamOptions:
    """TRAM's slam_args (tram-facts 1.6) and DROID's per-stage iteration counts (5.2)."""
    filter_thresh: float = 2.4
    warmup: int = 8
    keyframe_thresh: float = 4.0
    frontend_thresh: float = 16.0
    frontend_window: int = 25
    frontend_radius: int = 2
    frontend_nms: int = 1
    backend_thresh: float = 22.0
    backend_radius: int = 2
    backend_nms: int = 3
    beta: float = 0.3
    max_age: int = 25
    max_factors: int = 48                     # the frontend graph's edge budget
    frontend_ba_iters: int = 3
    backend_steps: tuple = (7, 12)
    upsample: bool = True
    low_memory: bool = False                  # frontend without stored volumes (filler, global BA never store)
    area: int = SLAM_AREA                     # image area the frames are resized to (TRAM: 384 x 512)
    device: str = "cpu"
    # "auto": TRAM's fp16 autocast with float16 feature, hidden and context storage on CUDA, fp32
    # elsewhere; or "fp32", "fp16", "bf16". Geometry and BA always run in float32/float64.
    precision: str = "auto"
    max_keyframes: int = MAX_KEYFRAMES        # 0: no cap


def _sane(coords: torch.Tensor) -> torch.Tensor:
    """Finite coordinates pass as DROID computes them; only a non-finite one (poses gone wild, where
    DROID would carry NaN on) is put far outside the image, where it reads zero correlation."""
    return torch.nan_to_num(coords, nan=-1e4, posinf=1e4, neginf=-1e4)


def mask_weights(weight: torch.Tensor, cells: torch.Tensor, ii: torch.Tensor) -> torch.Tensor:
    """TRAM: zero both flow components of edge (i -> j) wherever keyframe i's person mask is set."""
    return torch.where(cells[ii][..., None], torch.zeros_like(weight), weight)


@dataclass
class _Edges:
    ii: torch.Tensor
    jj: torch.Tensor
    net: torch.Tensor
    target: torch.Tensor
    weight: torch.Tensor
    age: torch.Tensor
    corr: list = field(default_factory=list)   # one CorrPyramid per edge (frontend) or empty (global BA)


class DroidSLAM:
    def __init__(self, net: DroidNet, K8: torch.Tensor, options: SlamOptions | None = None):
        self.net = net.eval()
        self.opt = options or SlamOptions()
        self.dev = torch.device(self.opt.device)
        self.K8 = K8.to(self.dev, torch.float32)      # (4,) at 1/8 of the SLAM image
        self.tstamp: list[int] = []
        self.poses = self.disps = self.fmaps = self.hidden = self.inp = self.cells = None
        self.eta: torch.Tensor | None = None
        self.upmask: torch.Tensor | None = None
        self.edges: _Edges | None = None
        self.inactive: _Edges | None = None
        self.initialized = False
        self.next_state: tuple | None = None       # (pose (1,7), disparity) for the next keyframe
        self.max_factors = self.opt.max_factors
        # frontend: a stored volume per edge, as DROID; global BA, filler, low_memory: built per lookup
        self.dense_corr = not self.opt.low_memory
        self.stats = {"update_calls": 0}
        self.amp_dtype = _amp_dtype(self.opt.precision, self.dev)
        self.store_dtype = self.amp_dtype or torch.float32
        self.filter_context: tuple | None = None    # the motion filter's (hidden, inp) of the last keyframe
        self.up_disps: torch.Tensor | None = None   # the disparities each keyframe was last upsampled from

    def amp(self):
        return torch.autocast(self.dev.type, dtype=self.amp_dtype or torch.float32,
                              enabled=self.amp_dtype is not None)

    # -- keyframe buffers ---------------------------------------------------------------------

    @property
    def count(self) -> int:
        return len(self.tstamp)

    def _append(self, t, fmap, hidden, inp, cells):
        h, w = fmap.shape[-2:]
        # DROID's buffers start at identity / disparity 1; once the frontend runs it presets the next
        # slot to the last keyframe's pose and a mean disparity
        pose = lie.identity((1,), device=self.dev)
        disp = torch.ones(1, h, w, device=self.dev)
        if self.next_state is not None:
            pose, disp = self.next_state[0].clone(), disp * self.next_state[1]
        cat = (lambda a, b: b if a is None else torch.cat([a, b]))
        self.poses, self.disps = cat(self.poses, pose), cat(self.disps, disp)
        self.fmaps, self.hidden, self.inp = cat(self.fmaps, fmap), cat(self.hidden, hidden), cat(self.inp, inp)
        self.up_disps = cat(self.up_disps, disp)
        self.cells = cat(self.cells, cells[None].to(self.dev))
        self.eta = cat(self.eta, torch.full((1, h, w), 1e-6, device=self.dev))
        self.upmask = cat(self.upmask, torch.zeros(1, 576, h, w, device=self.dev))
        self.tstamp.append(t)

    def _remove_keyframe(self, k: int):
        keep = [i for i in range(self.count) if i != k]
        for name in ("poses", "disps", "fmaps", "hidden", "inp", "cells", "eta", "upmask", "up_disps"):
            setattr(self, name, getattr(self, name)[keep])
        del self.tstamp[k]
        for attr in ("edges", "inactive"):
            e = getattr(self, attr)
            if e is None:
                continue
            m = (e.ii != k) & (e.jj != k)
            e = self._select(e, m)
            e.ii = e.ii - (e.ii > k).long()
            e.jj = e.jj - (e.jj > k).long()
            setattr(self, attr, e)

    # -- network --------------------------------------------------------------------------------

    def encode(self, image: torch.Tensor):
        x = DroidNet.normalise(image[None].to(self.dev))
        with self.amp():
            hidden, inp = self.net.context(x)
            fmap = self.net.features(x)
        return fmap.to(self.store_dtype), hidden.to(self.store_dtype), inp.to(self.store_dtype)

    def motion_filter(self, t: int, image: torch.Tensor, cells: torch.Tensor) -> bool:
        """Adds frame t as a keyframe when the update operator's flow from the last keyframe is large.

        As DROID's motion_filter.py:69, keyframe 0 is stored with channel 0 of its hidden state and
        context broadcast to all 128 channels (net[0,0], inp[0,0]); the filter itself and every
        later keyframe use the full maps."""
        fmap, hidden, inp = self.encode(image)
        if self.count == 0:
            self.filter_context = (hidden, inp)
            self._append(t, fmap, hidden[:, :1].expand_as(hidden).clone(), inp[:, :1].expand_as(inp).clone(), cells)
            return True
        h, w = fmap.shape[-2:]
        coords = pixel_grid(h, w, device=self.dev)[None]
        zero = torch.zeros(1, 4, h, w, device=self.dev)
        with self.amp():
            corr = CorrPyramid(self.fmaps[-1:], fmap)(coords)
            c = self.net.update.corr_encoder(corr)
            m = self.net.update.flow_encoder(zero)
            gru = self.net.update.gru(*self.filter_context, c, m)
            delta = self.net.update.delta(gru).float()
        if float(delta.norm(dim=1).mean()) > self.opt.filter_thresh:
            if 0 < self.opt.max_keyframes <= self.count:
                raise RuntimeError(f"DROID-SLAM keeps at most {self.opt.max_keyframes} keyframes (TRAM's buffer) and "
                                   f"frame {t} would be one more: track a shorter frame range (--start/--end)")
            self.filter_context = (hidden, inp)
            self._append(t, fmap, hidden, inp, cells)
            return True
        return False

    # -- factor graph ---------------------------------------------------------------------------

    @staticmethod
    def _select(e: _Edges, m: torch.Tensor) -> _Edges:
        idx = torch.nonzero(m).squeeze(1).tolist()
        net = e.net[m] if len(e.net) else e.net          # retired edges keep no hidden state
        return _Edges(e.ii[m], e.jj[m], net, e.target[m], e.weight[m], e.age[m],
                      [e.corr[i] for i in idx] if e.corr else [])

    def _new_edges(self, ii, jj) -> _Edges:
        coords, _ = reproject(self.poses, self.disps, self.K8.expand(self.count, 4), ii, jj)
        with self.amp():
            corr = [CorrPyramid(self.fmaps[i:i + 1], self.fmaps[j:j + 1]) for i, j in zip(ii.tolist(), jj.tolist())] \
                if self.dense_corr else []
        return _Edges(ii, jj, self.hidden[ii].clone(), coords, torch.zeros_like(coords),
                      torch.zeros(len(ii), dtype=torch.long, device=self.dev), corr)

    def add_edges(self, ii, jj, remove: bool = False):
        """New edges (not already active or retired) start from the current reprojection, zero
        weight and the source keyframe's context. With `remove`, edges beyond the budget are retired
        first, selected as DROID does (a position mask built from the age ranking)."""
        ii, jj = torch.as_tensor(ii, device=self.dev).long(), torch.as_tensor(jj, device=self.dev).long()
        have = set()
        for e in (self.edges, self.inactive):
            if e is not None:
                have |= set(zip(e.ii.tolist(), e.jj.tolist()))
        keep = torch.tensor([(a, b) not in have for a, b in zip(ii.tolist(), jj.tolist())], dtype=torch.bool,
                            device=self.dev)
        ii, jj = ii[keep], jj[keep]
        if len(ii) == 0:
            return
        active = 0 if self.edges is None else len(self.edges.ii)
        if remove and 0 < self.max_factors < active + len(ii):
            rank = torch.argsort(self.edges.age)
            self.retire_edges(rank >= self.max_factors - len(ii))
        new = self._new_edges(ii, jj)
        self.edges = new if self.edges is None else self._concat(self.edges, new)

    @staticmethod
    def _concat(a: _Edges, b: _Edges) -> _Edges:
        return _Edges(torch.cat([a.ii, b.ii]), torch.cat([a.jj, b.jj]), torch.cat([a.net, b.net]),
                      torch.cat([a.target, b.target]), torch.cat([a.weight, b.weight]), torch.cat([a.age, b.age]),
                      a.corr + b.corr)

    def retire_edges(self, m: torch.Tensor):
        """Drop edges m from the active graph, keeping their last target and weight for BA."""
        old = self._select(self.edges, m)
        old.corr, old.net = [], old.net[:0]
        if self.inactive is None:
            self.inactive = old
        else:
            self.inactive = _Edges(torch.cat([self.inactive.ii, old.ii]), torch.cat([self.inactive.jj, old.jj]),
                                   old.net, torch.cat([self.inactive.target, old.target]),
                                   torch.cat([self.inactive.weight, old.weight]),
                                   torch.cat([self.inactive.age, old.age]))
        self.edges = self._select(self.edges, ~m)

    def distance(self, ii, jj, beta: float | None = None) -> torch.Tensor:
        """Bidirectional mean induced flow between keyframes (DROID's frame distance)."""
        ii, jj = torch.as_tensor(ii, device=self.dev).long(), torch.as_tensor(jj, device=self.dev).long()
        K = self.K8.expand(self.count, 4)
        beta = self.opt.beta if beta is None else beta
        return 0.5 * (frame_distance(self.poses, self.disps, K, ii, jj, beta)
                      + frame_distance(self.poses, self.disps, K, jj, ii, beta))

    def proximity_edges(self, t0: int, t1: int, rad: int, nms: int, thresh: float, beta: float = 0.25,
                        remove: bool = False):
        """DROID's edge proposal: temporal neighbours within `rad`, then the closest pairs (by frame
        distance below `thresh`) among keyframes i >= t0, j >= t1, with non-maximum suppression
        around every chosen or existing pair."""
        t = self.count
        ix, jx = torch.arange(t0, t), torch.arange(t1, t)
        ii, jj = (a.reshape(-1) for a in torch.meshgrid(ix, jx, indexing="ij"))
        d = self.distance(ii, jj, beta).cpu().clone() if len(ii) else torch.zeros(0)
        d[(ii - rad) < jj] = float("inf")
        d[d > 100] = float("inf")
        ncols = t - t1

        def suppress(i, j):
            r = max(min(abs(i - j) - 2, nms), 0)
            for di in range(-nms, nms + 1):
                for dj in range(-nms, nms + 1):
                    if abs(di) + abs(dj) <= r and t0 <= i + di < t and t1 <= j + dj < t:
                        d[(i + di - t0) * ncols + (j + dj - t1)] = float("inf")

        existing = []
        for e in (self.edges, self.inactive):
            if e is not None:
                existing += list(zip(e.ii.tolist(), e.jj.tolist()))
        for i, j in existing:
            suppress(i, j)
        es = []
        for i in range(t0, t):
            for j in range(max(i - rad - 1, 0), i):
                es += [(i, j), (j, i)]
                if j >= t1:
                    d[(i - t0) * ncols + (j - t1)] = float("inf")
        for k in torch.argsort(d).tolist():
            if d[k] > thresh:
                continue          # factor_graph.py:374: a suppressed candidate is passed over, not the end
            if len(es) > self.max_factors:
                break
            i, j = int(ii[k]), int(jj[k])
            es += [(i, j), (j, i)]
            suppress(i, j)
        if es:
            a, b = zip(*es)
            self.add_edges(list(a), list(b), remove)

    def update(self, t0: int | None = None, t1: int | None = None, ba_iters: int = 3, lm=1e-4, ep=0.1,
               low_memory: bool = False, corr_fn=None, global_ba: bool = False):
        """One update-operator pass over the active edges, TRAM's weight masking, then BA.

        The disparities a keyframe is upsampled from follow DROID: the frontend's update upsamples
        after its BA, the global BA's update_lowmem before it (factor_graph.py:296-297, BA at :315)."""
        e = self.edges
        K = self.K8.expand(self.count, 4)
        coords = _sane(reproject(self.poses, self.disps, K, e.ii, e.jj)[0])
        h, w = coords.shape[1:3]
        grid = pixel_grid(h, w, device=self.dev)
        motion = torch.cat([coords - grid, e.target - coords], dim=-1).permute(0, 3, 1, 2)
        if corr_fn is None and not self.dense_corr:
            corr_fn, low_memory = OnTheFlyCorr(self.fmaps), True
        if low_memory:
            # chunks of 8 source keyframes, so the per-source mean in GraphAgg stays whole
            net = torch.empty_like(e.net)
            delta = torch.empty_like(coords)
            weight = torch.empty_like(coords)
            for first in range(0, int(e.ii.max()) + 1, 8):
                v = torch.nonzero((e.ii >= first) & (e.ii < first + 8)).squeeze(1)
                if len(v) == 0:
                    continue
                with self.amp():
                    corr = corr_fn(coords[v], e.ii[v], e.jj[v])
                    net[v], d, wt, sources, eta, upmask = self.net.update(
                        e.net[v], self.inp[e.ii[v]], corr, motion[v], e.ii[v])
                delta[v], weight[v] = d.float(), wt.float()
                self.eta[sources], self.upmask[sources] = eta.float(), upmask.float()
        else:
            with self.amp():
                corr = torch.cat([c(coords[n:n + 1]) for n, c in enumerate(e.corr)])
                net, delta, weight, sources, eta, upmask = self.net.update(e.net, self.inp[e.ii], corr, motion, e.ii)
            delta, weight = delta.float(), weight.float()
            self.eta[sources], self.upmask[sources] = eta.float(), upmask.float()
        sources = torch.unique(e.ii)
        if global_ba:
            self.up_disps[sources] = self.disps[sources]
        e.net, e.target = net.to(self.store_dtype), coords + delta
        e.weight = mask_weights(weight, self.cells, e.ii)
        self.stats["update_calls"] += 1
        if t0 is None:
            t0 = max(1, int(e.ii.min()) + 1)
        ii, jj, target, wts = e.ii, e.jj, e.target, e.weight
        if self.inactive is not None and len(self.inactive.ii):
            m = (self.inactive.ii >= t0 - 3) & (self.inactive.jj >= t0 - 3)
            ii, jj = torch.cat([self.inactive.ii[m], ii]), torch.cat([self.inactive.jj[m], jj])
            target = torch.cat([self.inactive.target[m], target])
            wts = torch.cat([self.inactive.weight[m], wts])
        self.poses, self.disps = bundle_adjust(self.poses, self.disps, K, target, wts, self.eta, ii, jj, t0=t0,
                                               t1=t1, iters=ba_iters, lm=lm, ep=ep)
        if not global_ba:
            self.up_disps[sources] = self.disps[sources]
        e.age += 1

    # -- stages ---------------------------------------------------------------------------------

    @torch.no_grad()
    def frontend(self):
        o = self.opt
        if not self.initialized:
            if self.count < o.warmup:
                return
            t = self.count
            self.add_edges(*zip(*[(i, j) for i in range(t) for j in range(t) if i != j and abs(i - j) <= 3]))
            for _ in range(8):
                self.update(t0=1, ba_iters=o.frontend_ba_iters)
            self.proximity_edges(0, 0, rad=2, nms=2, thresh=o.frontend_thresh)
            for _ in range(8):
                self.update(t0=1, ba_iters=o.frontend_ba_iters)
            self.initialized = True
            self.next_state = (self.poses[-1:], float(self.disps[-4:].mean()))
            self.retire_edges(self.edges.ii < o.warmup - 4)
            return
        if self.edges is not None and len(self.edges.ii):
            self.retire_edges(self.edges.age > o.max_age)
        t = self.count
        self.proximity_edges(max(t - 5, 0), max(t - o.frontend_window, 0), rad=o.frontend_radius,
                             nms=o.frontend_nms, thresh=o.frontend_thresh, beta=o.beta, remove=True)
        for _ in range(4):
            self.update(ba_iters=o.frontend_ba_iters)
        if t >= 4 and float(self.distance([t - 3], [t - 2])) < o.keyframe_thresh:
            self._remove_keyframe(t - 2)
        else:
            for _ in range(2):
                self.update(ba_iters=o.frontend_ba_iters)
        self.next_state = (self.poses[-1:], float(self.disps[-1].mean()))

    @torch.no_grad()
    def global_ba(self, steps: int):
        """The backend: mean disparity normalised to 1, a fresh proximity graph over all keyframes,
        on-the-fly correlation, `steps` update passes each followed by 2 BA iterations."""
        o = self.opt
        if self.count < 2:
            return
        s = float(self.disps.mean())
        self.disps = self.disps / s
        self.poses = torch.cat([self.poses[:, :3] * s, self.poses[:, 3:]], dim=-1)
        self.edges = self.inactive = None
        t = self.count
        self.max_factors, self.dense_corr = 16 * t, False
        self.proximity_edges(0, 0, rad=o.backend_radius, nms=o.backend_nms, thresh=o.backend_thresh, beta=o.beta)
        corr_fn = OnTheFlyCorr(self.fmaps)
        for _ in range(steps):
            self.update(t0=1, t1=t, ba_iters=2, lm=1e-5, ep=1e-2, low_memory=True, corr_fn=corr_fn, global_ba=True)

    def reprojection_error(self) -> float:
        """TRAM's cal_err: mean |target - reprojection| over the final graph, 1/8-res pixels."""
        e = self.edges
        coords, _ = reproject(self.poses, self.disps, self.K8.expand(self.count, 4), e.ii, e.jj)
        return float((e.target - coords).norm(dim=-1).mean())

    @torch.no_grad()
    def fill(self, images: torch.Tensor, chunk: int = 16) -> torch.Tensor:
        """Poses of every frame: keyframe poses interpolated, then 6 motion-only passes per chunk of
        16 frames with edges from the keyframes on either side (keyframe masks apply)."""
        n = len(images)
        ts = torch.tensor(self.tstamp)
        out = torch.zeros(n, 7)
        for start in range(0, n, chunk):
            tt = torch.arange(start, min(start + chunk, n))
            k0 = (torch.searchsorted(ts, tt, right=True) - 1).clamp(min=0)
            k1 = torch.where(k0 < len(ts) - 1, k0 + 1, k0)
            dt = (ts[k1] - ts[k0]).double() + 1e-3
            frac = ((tt - ts[k0]).double() / dt).clamp(0, 1).to(self.poses.dtype)
            P = lie.interpolate(self.poses[k0].cpu(), self.poses[k1].cpu(), frac)
            out[tt] = self._refine_frames(images[tt], P.to(self.dev), k0, k1).cpu()
        return out

    def _refine_frames(self, images, P, k0, k1):
        M, m = self.count, len(images)
        feats = [self.encode(img)[0] for img in images]
        fmaps = torch.cat([self.fmaps] + feats)
        poses = torch.cat([self.poses, P])
        disps = torch.cat([self.disps, torch.ones((m,) + self.disps.shape[1:], device=self.dev)])
        cells = torch.cat([self.cells, torch.zeros((m,) + self.cells.shape[1:], dtype=torch.bool, device=self.dev)])
        ii, jj = filler_edges(k0.to(self.dev), k1.to(self.dev), torch.arange(M, M + m, device=self.dev))
        K = self.K8.expand(M + m, 4)
        coords, _ = reproject(poses, disps, K, ii, jj)
        net = self.hidden[ii].clone()
        target = coords
        corr = OnTheFlyCorr(fmaps)
        grid = pixel_grid(*coords.shape[1:3], device=self.dev)
        for _ in range(6):
            coords = _sane(reproject(poses, disps, K, ii, jj)[0])
            motion = torch.cat([coords - grid, target - coords], dim=-1).permute(0, 3, 1, 2)
            with self.amp():
                net, delta, weight, _, _, _ = self.net.update(net, self.inp[ii], corr(coords, ii, jj), motion, ii)
            target, weight = coords + delta.float(), weight.float()
            weight = mask_weights(weight, cells, ii)
            poses, _ = bundle_adjust(poses, disps, K, target, weight, None, ii, jj, t0=M, t1=M + m, iters=3,
                                     motion_only=True)
        return poses[M:]

    def upsampled_depths(self) -> torch.Tensor:
        """Keyframe disparities at the SLAM image size by the network's convex upsampling (DROID's
        disps_up, which TRAM's metric scale reads)."""
        return convex_upsample(self.up_disps, self.upmask)


def filler_edges(k0: torch.Tensor, k1: torch.Tensor, frames: torch.Tensor):
    """The trajectory filler's edges (k0 -> frame) then (k1 -> frame). DROID adds the second batch
    through its repeat filter (trajectory_filler.py:73-74, factor_graph.py:96), so after the last
    keyframe, where k1 == k0, the edge is there once."""
    second = k1 != k0
    return torch.cat([k0, k1[second]]), torch.cat([frames, frames[second]])


def _amp_dtype(precision: str, device: torch.device):
    if precision == "auto":
        precision = "fp16" if device.type == "cuda" else "fp32"
    table = {"fp32": None, "fp16": torch.float16, "bf16": torch.bfloat16}
    if precision not in table:
        raise ValueError(f"DROID precision must be auto, fp32, fp16 or bf16, not {precision!r}")
    return table[precision]


def run_slam(net: DroidNet, images: torch.Tensor, cells: torch.Tensor, K8: torch.Tensor,
             options: SlamOptions | None = None, fill: bool = True, reporter=None, fill_images=None):
    """Tracks all frames; with fewer keyframes than the warmup the frontend never starts and only the
    global BA runs, as in DROID. The filler reads `fill_images` when given: TRAM re-reads the video
    for it, so those frames are not blacked out (the keyframe confidence masks still apply)."""
    slam = DroidSLAM(net, K8, options)
    n = len(images)
    with torch.no_grad():
        for t in range(n):
            if slam.motion_filter(t, images[t], cells[t]):
                slam.frontend()
            if reporter is not None:
                reporter.progress("camera", t + 1, n, f"tracking: {slam.count} keyframes")
        for steps in slam.opt.backend_steps:
            slam.global_ba(steps)
            if reporter is not None:
                reporter.progress("camera", n, n, f"global bundle adjustment ({steps} steps)")
    poses = slam.fill(images if fill_images is None else fill_images) if fill and slam.count > 1 else None
    return slam, poses
