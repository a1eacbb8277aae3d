"""TRAM's camera stage on masked DROID-SLAM (tram_engine.camera.droid.slam): the frames and person
masks prepared as TRAM prepares them, the static-camera test and the focal search on short runs over
every 10th frame, then the run on all frames, its poses and keyframe depths as a CameraEstimate."""

from __future__ import annotations

import time

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from ..base import CameraEstimate
from . import lie
from .net import DroidNet
from .slam import SLAM_AREA, DroidSLAM, SlamOptions, run_slam

FOCAL_CANDIDATES = tuple(range(500, 1401, 100))


def slam_size(H0: int, W0: int, area: int = SLAM_AREA) -> tuple[int, int, int, int]:
    """(h1, w1) resized, (H, W) after cropping to multiples of 8 from the top-left (tram-facts 1.4)."""
    s = np.sqrt(area / (H0 * W0))
    h1, w1 = int(H0 * s), int(W0 * s)
    return h1, w1, h1 - h1 % 8, w1 - w1 % 8


def resample_mask(mask: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """TRAM's preprocess_masks: the uint8 0/1 mask through torchvision Resize(antialias=True), i.e. an
    antialiased bilinear resize rounded back to uint8 (half to even: exactly 0.5 is not a person).
    size: (H, W). Returns bool."""
    m = torch.from_numpy((np.asarray(mask) > 0).astype(np.float32))[None, None]
    r = F.interpolate(m, size=size, mode="bilinear", align_corners=False, antialias=True)
    return (torch.round(r[0, 0]) > 0).numpy()


def prepare(frames, masks, area: int = SLAM_AREA):
    """BGR frames -> masked uint8-range tensors (N,3,H,W), person cells (N,H/8,W/8) bool, size info."""
    H0, W0 = frames[0].shape[:2]
    h1, w1, H, W = slam_size(H0, W0, area)
    images, cells = [], []
    for n, frame in enumerate(frames):
        img = cv2.resize(frame, (w1, h1))[:H, :W].copy()          # OpenCV's default (bilinear), as DROID's reader
        mask = None if masks is None else masks[n]
        if mask is not None:
            # TRAM stretches the mask straight to (H, W) and to (H/8, W/8)
            img[resample_mask(mask, (H, W))] = 0
            cells.append(resample_mask(mask, (H // 8, W // 8)))
        else:
            cells.append(np.zeros((H // 8, W // 8), bool))
        images.append(torch.from_numpy(img).permute(2, 0, 1))
    return torch.stack(images), torch.from_numpy(np.stack(cells)), (H0, W0, h1, w1, H, W)


def load_droid(path, device: str = "cpu") -> DroidNet:
    """DroidNet with the weights of `path` (droid.pth), loaded as TRAM loads them; errors name the file."""
    from ...models.checkpoint import checkpoint_spec, load_module, read_checkpoint

    return load_module(DroidNet, checkpoint_spec("droid"), read_checkpoint(path), str(path), device)


def _score(net, images, cells, K8, options) -> tuple[int, float]:
    short = SlamOptions(**{**options.__dict__, "frontend_window": 10, "frontend_thresh": 10.0,
                           "upsample": False, "backend_steps": (12,)})
    slam, _ = run_slam(net, images, cells, K8, short, fill=False)
    err = slam.reprojection_error() if slam.count > 1 and slam.edges is not None else float("inf")
    return slam.count, err


def _keyframe_samples(slam: DroidSLAM, R, t, K_slam, cells, scale_xy, stride: int, start: int, max_points=20000):
    """Upsampled keyframe depths on a `stride` pixel grid of the SLAM image: (frame, uv in source
    pixels, depth) for the scale module, and the background samples as world points (for the floor)."""
    up = slam.upsampled_depths().cpu().numpy()
    H, W = up.shape[1:]
    ys, xs = (a.ravel() for a in np.mgrid[0:H:stride, 0:W:stride])
    uv = np.stack([xs / scale_xy[0], ys / scale_xy[1]], -1)
    fx, fy, cx, cy = K_slam.tolist()
    rays = np.stack([(xs - cx) / fx, (ys - cy) / fy, np.ones(len(xs))], -1)
    depths, points = [], []
    for k, f in enumerate(slam.tstamp):
        disp = up[k][ys, xs]
        ok = disp > 0
        depth = 1.0 / disp[ok]
        depths.append((start + f, uv[ok], depth))
        background = ~cells[f].numpy()[ys // 8, xs // 8][ok]
        cam = rays[ok][background] * depth[background][:, None]
        points.append(cam @ R[f].T + t[f])
    points = np.concatenate(points)
    if len(points) > max_points:
        points = points[np.linspace(0, len(points) - 1, max_points).astype(int)]
    return depths, points


def estimate(frames, masks=None, net: DroidNet | None = None, weights=None, intrinsics=None, focal=None,
             options: SlamOptions | None = None, start: int = 0, depth_stride: int = 4,
             reporter=None) -> CameraEstimate:
    """TRAM's camera: static test and focal search on every 10th frame (at most 50), then masked
    DROID-SLAM on all frames. frames: BGR images; masks: person masks (non-zero = person) or None."""
    t_start = time.perf_counter()
    options = options or SlamOptions()
    if net is None:
        if weights is None:
            raise ValueError("the paper camera backend needs droid.pth (weights=...) or a DroidNet")
        net = load_droid(weights, options.device)
    frames = list(frames)
    images, cells, (H0, W0, h1, w1, H, W) = prepare(frames, masks, options.area)
    sx, sy = w1 / W0, h1 / H0

    def k8(K0):
        return torch.tensor([K0[0] * sx, K0[1] * sy, K0[2] * sx, K0[3] * sy], dtype=torch.float32) / 8

    if intrinsics is not None:
        K0, source = np.asarray(intrinsics, float), "user"
    elif focal is not None:
        K0, source = np.array([focal, focal, W0 / 2, H0 / 2]), "user"
    else:
        K0, source = np.array([max(H0, W0)] * 2 + [W0 / 2, H0 / 2], float), "default"
    sub = list(range(0, len(frames), 10))[:50]
    if reporter is not None:
        reporter.progress("camera", 0, len(frames), "static-camera test")
    count, err = _score(net, images[sub], cells[sub], k8(K0), options)
    n = len(frames)
    if count <= 1:
        est = CameraEstimate(R=np.tile(np.eye(3), (n, 1, 1)), t=np.zeros((n, 3)), intrinsics=K0, valid=np.ones(n, bool),
                             start=start, image_size=(W0, H0), static=True, focal_source=source, keyframes=[start])
        est.warnings.append("static camera: DROID kept at most one keyframe; identity poses (as TRAM does)")
        est.stats = {"seconds_total": time.perf_counter() - t_start}
        return est
    search = {}
    if source == "default":
        search[float(K0[0])] = err
        for f in FOCAL_CANDIDATES:
            if reporter is not None:
                reporter.progress("camera", 0, len(frames), f"focal search: {f} px")
            search[float(f)] = _score(net, images[sub], cells[sub], k8([f, f, K0[2], K0[3]]), options)[1]
        best = min(search, key=search.get)
        K0 = np.array([best, best, K0[2], K0[3]])
        source = "estimated:reprojection-search"
    slam, poses = run_slam(net, images, cells, k8(K0), options, reporter=reporter,
                           fill_images=prepare(frames, None, options.area)[0])
    G = poses.double()
    cam = lie.inverse(G)                                    # camera-to-world
    R = lie.quat_to_matrix(cam[:, 3:]).numpy()
    t = cam[:, :3].numpy()
    depths, points = [], None
    if options.upsample:
        depths, points = _keyframe_samples(slam, R, t, k8(K0) * 8, cells, (sx, sy), depth_stride, start)
    est = CameraEstimate(R=R, t=t, intrinsics=K0, valid=np.ones(n, bool), start=start, image_size=(W0, H0),
                         focal_source=source, keyframes=[start + f for f in slam.tstamp], points=points,
                         keyframe_depths=depths)
    est.stats = {"keyframes": slam.count, "reprojection_error_px8": slam.reprojection_error(),
                 "focal_search": search, "slam_size": (W, H), "seconds_total": time.perf_counter() - t_start}
    return est
