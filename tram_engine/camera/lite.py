"""Lite camera backend: masked COLMAP SfM on keyframes, then every other frame by tracked PnP.

The keyframes are mapped globally (GLOMAP: rotation averaging, then positions, then bundle
adjustment), with COLMAP's incremental mapper as the fallback when that map looks wrong.

TRAM removes human pixels from both the SLAM input and its bundle adjustment. Here the person
masks (dilated) are COLMAP feature masks, so no keypoint, match or BA residual comes from a
person. Only keyframes are mapped (selected by image motion); the frames between them are
registered against the map: the keyframe's map observations are tracked with Lucas-Kanade and
the pose solved by RANSAC PnP, starting from the interpolated pose. Frames that cannot be
registered keep the interpolated pose and are flagged invalid, never dropped.
"""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..geometry import matrix_to_quat, quat_to_matrix
from ..progress import NullReporter
from .base import CameraEstimate
from .keyframe_map import (MAX_FINAL_FOCAL_CHANGE, MIN_SEARCH_KEYFRAMES, SEARCH_KEYFRAMES, KeyframeMap, map_key,
                           densify_keyframes, keyframe_poses, map_is_sound, map_keyframes, pinhole_params,
                           search_focal)
from .focal_profile import TOLERANCE, held_map, plausible_factor, profile_focal
from .keyframes import select_keyframes
from .overlay import screen_fixed_mask
from .rotation import ZOOM_FACTOR, analyse, chain_rotations, focal_from_homographies

log = logging.getLogger(__name__)

# Part of the camera stage's cache key: a change that moves cameras changes it (2: the focal profile;
# 3: a pan's focal down to 5 degrees, a zoom's focal per frame).
BACKEND = "colmap-3"

PROCESS_WIDTH = 640          # frames are mapped at most this wide
MASK_DILATION_PX = 4         # at the processing size
MIN_PNP_POINTS = 12


@dataclass
class LiteOptions:
    process_width: int = PROCESS_WIDTH
    max_features: int = 4096
    overlap: int = 8
    search_focal: bool | None = None     # None: search when no focal length is given
    search_keyframes: int | None = SEARCH_KEYFRAMES   # the focal search maps at most this many keyframes (None: all)
    search_all_starts: bool = False      # try every focal start even after a good one
    rotation: bool = True                # solve a rotation-dominant camera (no parallax) as rotation only
    mapper: str = "global"               # "global": GLOMAP, then incremental if that map looks wrong;
                                         # "incremental": COLMAP's incremental mapper alone
    threads: int = 1                     # COLMAP threads; more vary the result from run to run (image ids by
                                         # extraction order, per-thread RANSAC, parallel bundle adjustment)
    seed: int = 0


def estimate(frames, masks=None, intrinsics=None, focal=None, options: LiteOptions | None = None,
             reporter=None, workdir: str | None = None, start: int = 0) -> CameraEstimate:
    """frames: list of BGR images (source resolution) or an iterator; masks: matching list (non-zero = person)."""
    import pycolmap

    # COLMAP logs every step at INFO on stderr; keep warnings and errors only.
    pycolmap.logging.minloglevel = int(os.environ.get("TRAM_COLMAP_LOGLEVEL", "1"))
    options = options or LiteOptions()
    reporter = reporter or NullReporter()
    t0 = time.perf_counter()
    own_dir = workdir is None
    work = Path(workdir or tempfile.mkdtemp(prefix="tram-camera-"))
    try:
        images, grays, small_masks, scale, src_size = _prepare(frames, masks, options, work, reporter)
        n = len(grays)
        overlay = screen_fixed_mask(grays, small_masks)
        overlay_share = 0.0 if overlay is None else float(overlay.mean())
        if overlay is not None:
            small_masks = [overlay if m is None else np.maximum(m, overlay)
                           for m in (small_masks or [None] * n)]
            reporter.progress("camera", 0, n, f"screen overlay masked ({overlay.mean():.1%} of the image)")
        W0, H0 = src_size
        if intrinsics is not None:
            K0 = np.asarray(intrinsics, dtype=np.float64)
            focal_source = "user"
        elif focal is not None:
            K0 = np.array([focal, focal, W0 / 2.0, H0 / 2.0])
            focal_source = "user"
        else:
            K0 = np.array([max(W0, H0)] * 2 + [W0 / 2.0, H0 / 2.0])  # TRAM's default; the search replaces it
            focal_source = "estimated:bundle-adjustment"
        search = options.search_focal if options.search_focal is not None else focal_source != "user"
        selection = select_keyframes(grays, small_masks)
        t_select = time.perf_counter()
        if selection.static:
            est = _static_estimate(n, K0, focal_source if focal_source == "user" else "default", start)
            est.image_size = (W0, H0)
            est.stats = {"static_motion_px": selection.max_motion_px, "overlay_share": overlay_share,
                         "seconds_total": time.perf_counter() - t0}
            reporter.progress("camera", n, n, "static camera")
            return est
        kf = selection.keyframes
        motion = analyse(grays, small_masks, kf) if options.rotation else None
        if motion is not None and motion.label == "rotation":
            est = _rotation_estimate(grays, small_masks, K0 * scale, search, focal_source, motion, kf, reporter)
            est.intrinsics = est.intrinsics / scale
            if "focal_consistent_px" in est.stats:
                est.stats["focal_consistent_px"] = [f / scale for f in est.stats["focal_consistent_px"]]
            est.start, est.image_size = start, (W0, H0)
            est.stats.update(seconds_total=time.perf_counter() - t0, process_scale=scale, overlay_share=overlay_share,
                             focal_px=float(est.intrinsics[0]))
            return est
        if search:
            kf = densify_keyframes(kf, MIN_SEARCH_KEYFRAMES)
        reporter.progress("camera", 0, n, f"{len(kf)} keyframes")
        K_small = K0 * scale
        kmap = KeyframeMap(pycolmap, work, images, small_masks, kf, K_small, options)
        focal_trials, searched = [], None
        if search:
            f_small, focal_trials, searched = search_focal(kmap, (grays[0].shape[1], grays[0].shape[0]),
                                                           [images[f] for f in kf], options.search_keyframes,
                                                           options.search_all_starts, options.mapper)
            if f_small is not None:
                w, h = grays[0].shape[1], grays[0].shape[0]
                K_small = np.array([f_small, f_small, w / 2.0, h / 2.0])
        reference = None
        if searched is not None and map_is_sound(searched, len(kf)):
            rec, mapper, maps = searched, options.mapper, 0     # the search already mapped every keyframe
        else:
            rec, mapper, maps, reference = map_keyframes(kmap, K_small, refine_focal=search, mapper=options.mapper,
                                                         seed=options.seed)
            refined = pinhole_params(next(iter(rec.cameras.values())))[0] if rec is not None else None
            if search and (refined is None or abs(refined / K_small[0] - 1) > MAX_FINAL_FOCAL_CHANGE):
                # Refining on every keyframe failed, or ran away from the search's focal (a few
                # keyframes, little parallax): hold the search's value instead.
                rec, mapper, more, reference = map_keyframes(kmap, K_small, mapper=options.mapper, seed=options.seed)
                maps += more
        if search and rec is not None:
            final = pinhole_params(next(iter(rec.cameras.values())))[0]
            if rec is not searched:
                focal_trials.append((K_small[0], final, rec.compute_mean_reprojection_error()))
            reporter.progress("camera", 0, n, f"focal {final / scale:.0f} px")
        if rec is None or rec.num_reg_images() < 2:
            raise RuntimeError("the camera could not be reconstructed: too little texture or parallax outside the "
                               "person masks (try --focal, or check the masks)")
        focal_stats, focal_warnings = {}, []
        if search:
            rec, focal_source, focal_stats, focal_warnings = _judge_focal(pycolmap, rec, grays[0].shape, scale,
                                                                          options.threads, focal_source)
        t_map = time.perf_counter()
        cam = next(iter(rec.cameras.values()))
        fx_s, fy_s, cx_s, cy_s = pinhole_params(cam)
        K_small = np.array([fx_s, fy_s, cx_s, cy_s])
        R_cw, t_cw, measured, kf_obs = keyframe_poses(rec, kf, n)
        _register_between(grays, R_cw, t_cw, measured, kf_obs, K_small, reporter, n)
        R_wc = np.swapaxes(R_cw, 1, 2)
        C = -np.einsum("fij,fj->fi", R_wc, t_cw)
        K_src = K_small / scale
        if focal_source == "user" and intrinsics is not None:
            K_src = np.asarray(intrinsics, dtype=np.float64)
        points = np.array([p.xyz for p in rec.points3D.values()]) if rec.num_points3D() else np.zeros((0, 3))
        depths = []
        for f, (uv, xyz) in kf_obs.items():
            Xc = xyz @ R_cw[f].T + t_cw[f]
            depths.append((f + start, uv / scale, Xc[:, 2]))
        missing = [f + start for f in kf if f not in kf_obs]
        est = CameraEstimate(R=R_wc, t=C, intrinsics=K_src, valid=measured, start=start, image_size=(W0, H0),
                             static=False, focal_source=focal_source, keyframes=[f + start for f in kf],
                             points=points, keyframe_depths=depths)
        _, distorted, jumps, *_ = map_key(rec, len(kf), reference)
        if distorted:
            est.warnings.append(f"the camera map reprojects at {rec.compute_mean_reprojection_error():.2f} px after "
                                f"{maps} tries, more than a sound map would: the trajectory may be distorted")
        if jumps:
            est.warnings.append(f"the camera path jumps between two keyframes after {maps} tries: the map may be "
                                "split there")
        est.warnings += focal_warnings
        if missing:
            est.warnings.append(f"{len(missing)} keyframes were not registered by SfM (frames {missing[:10]}"
                                f"{'...' if len(missing) > 10 else ''}); their poses come from tracking")
        invalid = int(np.count_nonzero(~measured))
        if invalid:
            est.warnings.append(f"{invalid} of {n} frames could not be registered and hold interpolated poses")
        est.stats = {
            "motion_class": "general", "overlay_share": overlay_share,
            "parallax_px": None if motion is None else motion.median_parallax_px,
            "frames": n, "keyframes": len(kf), "registered_keyframes": len(kf_obs), "points": len(points),
            "reprojection_px": float(rec.compute_mean_reprojection_error()), "mapper": mapper, "maps": maps,
            "seconds_prepare_select": t_select - t0, "seconds_map": t_map - t_select,
            "seconds_register": time.perf_counter() - t_map, "seconds_total": time.perf_counter() - t0,
            "process_scale": scale, "focal_px": float(K_src[0]),
            "focal_trials": [(a / scale, None if b is None else b / scale, e) for a, b, e in focal_trials],
            **focal_stats,
        }
        reporter.progress("camera", n, n, "done")
        return est
    finally:
        if own_dir:
            shutil.rmtree(work, ignore_errors=True)


def _judge_focal(pycolmap, rec, small_shape, scale: float, threads: int, focal_source: str):
    """The focal profile of the final map (tram_engine.camera.focal_profile). Where the map barely
    measures the focal and its field of view is implausible, the map with the focal held at the
    nearest plausible one, if that reprojects within the tolerance. -> (map, focal source, stats,
    warnings)."""
    from ..metrics.plausibility import LIMITS

    t0 = time.perf_counter()
    profile = profile_focal(pycolmap, rec, threads)
    h, w = small_shape
    lo, hi = LIMITS.fov_long_deg
    # A hair inside the bound, so the checks that judge the result find it plausible.
    factor = plausible_factor(profile, max(w, h), (lo + 0.1, hi - 0.1))
    found = profile.focal
    moved = False
    if factor is not None:
        # The profile's error at the plausible focal is that of its thinned map; the whole map moves
        # only where that one is consistent.
        _, profile_error = held_map(pycolmap, profile.thinned, factor * found, threads)
        if profile_error <= (1 + TOLERANCE) * min(profile.errors.values()):
            rec, _ = held_map(pycolmap, rec, factor * found, threads)
            moved, focal_source = True, "estimated:bundle-adjustment+lens-prior"
            profile.errors[factor] = profile_error
    low, high, low_open, high_open = profile.consistent()
    stats = {"focal_profile": {f"{g:g}": e for g, e in sorted(profile.errors.items())},
             "focal_consistent_px": [low * found / scale, high * found / scale],
             "focal_consistent_open": [low_open, high_open], "seconds_focal_profile": time.perf_counter() - t0}
    warnings = []
    if profile.loose():
        def hfov(focal):
            return np.degrees(2 * np.arctan(0.5 * w / focal))

        span = (f"{'at most ' if low_open else ''}{low * found / scale:.0f} to {'at least ' if high_open else ''}"
                f"{high * found / scale:.0f} px ({hfov(high * found):.0f}-{hfov(low * found):.0f} degrees across)")
        kept = pinhole_params(next(iter(rec.cameras.values())))[0]
        choice = (f"the nearest plausible lens, {kept / scale:.0f} px ({hfov(kept):.0f} degrees), is used instead of "
                  f"{found / scale:.0f} px ({hfov(found):.0f} degrees)" if moved else
                  f"{found / scale:.0f} px ({hfov(found):.0f} degrees) is kept")
        warnings.append(f"the camera's motion barely measures the focal length: held anywhere from {span} the map "
                        f"reprojects within {TOLERANCE:.0%} as well; {choice}. Give --fov or --lens if you know "
                        "the lens")
    return rec, focal_source, stats, warnings


def _prepare(frames, masks, options, work: Path, reporter):
    """Resize to the processing width, write frames for COLMAP, keep small grayscale copies."""
    (work / "images").mkdir(parents=True, exist_ok=True)
    (work / "masks").mkdir(parents=True, exist_ok=True)
    images, grays, small_masks = [], [], []
    scale, src_size = 1.0, None
    kernel = None
    mask_iter = iter(masks) if masks is not None else None
    total = len(frames) if hasattr(frames, "__len__") else 0
    for i, img in enumerate(frames):
        if img is None or img.ndim != 3:
            raise ValueError(f"frame {i} is not a colour image")
        if src_size is None:
            src_size = (img.shape[1], img.shape[0])
            scale = min(1.0, options.process_width / img.shape[1])
        if (img.shape[1], img.shape[0]) != src_size:
            raise ValueError(f"frame {i} is {img.shape[1]}x{img.shape[0]}, the first frame {src_size[0]}x{src_size[1]}")
        small = img if scale == 1.0 else cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        name = f"{i:06d}.jpg"
        cv2.imwrite(str(work / "images" / name), small, [cv2.IMWRITE_JPEG_QUALITY, 95])
        images.append(name)
        grays.append(cv2.cvtColor(small, cv2.COLOR_BGR2GRAY))
        if mask_iter is not None:
            m = next(mask_iter, None)
            if m is None:
                small_masks.append(np.zeros(small.shape[:2], np.uint8))
            else:
                m = (np.asarray(m) > 0).astype(np.uint8)
                m = cv2.resize(m, (small.shape[1], small.shape[0]), interpolation=cv2.INTER_NEAREST)
                if kernel is None:
                    k = 2 * MASK_DILATION_PX + 1
                    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
                small_masks.append(cv2.dilate(m, kernel))
        if total and i % 20 == 0:
            reporter.progress("camera", i, total, "reading frames")
    if not images:
        raise ValueError("no frames to estimate a camera from")
    if all(float(g.std()) < 1.0 for g in grays[:: max(1, len(grays) // 10)]):
        raise ValueError("the frames are blank (no image content): cannot estimate a camera")
    if mask_iter is not None and all(m.mean() > 0.98 for m in small_masks):
        raise ValueError("the person masks cover the whole image in every frame: no background to track")
    return images, grays, (small_masks if mask_iter is not None else None), scale, src_size




def _interpolate(R_cw, t_cw, known: np.ndarray, frames) -> None:
    """Fill frames from the nearest known poses: slerp rotation, linear camera centre."""
    idx = np.flatnonzero(known)
    q = matrix_to_quat(R_cw[idx])
    C = -np.einsum("fji,fj->fi", R_cw[idx], t_cw[idx])
    for f in frames:
        j = np.searchsorted(idx, f)
        if j == 0 or j == len(idx):
            k = idx[0] if j == 0 else idx[-1]
            R_cw[f], t_cw[f] = R_cw[k], t_cw[k]
            continue
        a, b = idx[j - 1], idx[j]
        w = (f - a) / (b - a)
        qa, qb = q[j - 1], q[j]
        if np.dot(qa, qb) < 0:
            qb = -qb
        dot = np.clip(np.dot(qa, qb), -1.0, 1.0)
        theta = np.arccos(dot)
        if theta < 1e-8:
            qi = qa
        else:
            qi = (np.sin((1 - w) * theta) * qa + np.sin(w * theta) * qb) / np.sin(theta)
        Ri = quat_to_matrix(qi)
        Ci = (1 - w) * C[j - 1] + w * C[j]
        R_cw[f] = Ri
        t_cw[f] = -Ri @ Ci


def _register_between(grays, R_cw, t_cw, measured, observations, K, reporter, n) -> None:
    """PnP for every frame that SfM did not pose, from map points tracked out of the nearest keyframe."""
    keyed = np.flatnonzero(measured)
    todo = [f for f in range(n) if not measured[f]]
    if not todo:
        return
    guess_R, guess_t = R_cw.copy(), t_cw.copy()
    _interpolate(guess_R, guess_t, measured, todo)
    Kmat = np.array([[K[0], 0, K[2]], [0, K[1], K[3]], [0, 0, 1.0]])
    anchors = [f for f in keyed if f in observations]
    solved = 0
    for seg_start, seg_end, direction in _segments(anchors, n):
        uv, xyz = observations[seg_start]
        pts = uv.astype(np.float32).reshape(-1, 1, 2)
        prev = grays[seg_start]
        f = seg_start + direction
        while f != seg_end and 0 <= f < n:
            if measured[f]:
                break
            nxt, status, _ = cv2.calcOpticalFlowPyrLK(prev, grays[f], pts, None, winSize=(21, 21), maxLevel=3)
            ok = status.ravel() == 1
            pts, xyz = nxt[ok], xyz[ok]
            prev = grays[f]
            R0, t0 = guess_R[f], guess_t[f]
            if len(pts) >= MIN_PNP_POINTS:
                rvec0, _ = cv2.Rodrigues(R0)
                good, rvec, tvec, inliers = cv2.solvePnPRansac(
                    xyz, pts.reshape(-1, 2).astype(np.float64), Kmat, None, rvec=rvec0.copy(), tvec=t0.copy(),
                    useExtrinsicGuess=True, iterationsCount=100, reprojectionError=2.0, confidence=0.999,
                    flags=cv2.SOLVEPNP_ITERATIVE)
                if good and inliers is not None and len(inliers) >= MIN_PNP_POINTS:
                    inl = inliers.ravel()
                    rvec, tvec = cv2.solvePnPRefineLM(xyz[inl], pts.reshape(-1, 2)[inl].astype(np.float64), Kmat,
                                                      None, rvec, tvec)
                    R_cw[f] = cv2.Rodrigues(rvec)[0]
                    t_cw[f] = tvec.ravel()
                    measured[f] = True
                    solved += 1
                    # keep only the inliers for the next frame
                    pts, xyz = pts[inl], xyz[inl]
            f += direction
        if solved % 25 == 0:
            reporter.progress("camera", int(np.count_nonzero(measured)), n, "registering frames")
    failed = [f for f in range(n) if not measured[f]]
    if failed:
        _interpolate(R_cw, t_cw, measured.copy(), failed)


def _segments(anchors, n):
    """(from keyframe, stop frame, direction): forward from each anchor to the next, backward before the first."""
    if not anchors:
        return []
    segs = [(anchors[0], -1, -1)]
    for a, b in zip(anchors, anchors[1:] + [n]):
        segs.append((a, b, +1))
    return segs


def _rotation_estimate(grays, masks, K_small, search: bool, focal_source: str, motion, keyframes,
                       reporter) -> CameraEstimate:
    """A camera that turns in place: rotations from the homographies, the centre held at the origin,
    the focal from the same homographies when it is not given (processing pixels)."""
    n = len(grays)
    h, w = grays[0].shape
    warnings, consistent = [], {}
    if search:
        fit = focal_from_homographies([p.H for p in motion.pairs], (w, h))
        if fit is None:
            warnings.append("the camera turns too little to measure its focal length: TRAM's default "
                            f"(max(W, H), a {np.degrees(2 * np.arctan(0.5 * w / K_small[0])):.0f} deg field of view) "
                            "is used; give --focal if you know it")
            focal_source = "default"
        else:
            K_small = np.array([fit.focal, fit.focal, w / 2.0, h / 2.0])
            focal_source = "estimated:rotation"
            consistent = {"focal_consistent_px": [fit.low, fit.high],
                          "focal_consistent_open": [fit.low_open, fit.high_open]}
    K = np.array([[K_small[0], 0, K_small[2]], [0, K_small[1], K_small[3]], [0, 0, 1.0]])
    fixed, zoomed, zoom, measured = chain_rotations(grays, masks, K, keyframes, reporter)
    zoom_ratio = float(zoom.max() / zoom.min())
    zooming = zoom_ratio > ZOOM_FACTOR
    if zooming:
        warnings.append(f"the focal length changes over the clip (a zoom, {zoom_ratio:.2f}x from shortest to longest): "
                        "the rotations, the bodies and the camera's lens follow it frame by frame")
    warnings.append("the camera mostly rotates (no parallax in the background): solved as a rotation about a "
                    "fixed centre")
    invalid = int(np.count_nonzero(~measured))
    if invalid:
        warnings.append(f"{invalid} of {n} frames could not be registered and hold the previous frame's rotation")
    est = CameraEstimate(R=zoomed if zooming else fixed, t=np.zeros((n, 3)), intrinsics=np.asarray(K_small, float),
                         valid=measured, focal_source=focal_source, keyframes=[0], warnings=warnings,
                         focal_scale=zoom if zooming else None)
    est.stats = {"motion_class": "rotation+zoom" if zooming else "rotation", "frames": n,
                 "rotation_share": motion.rotation_share, "parallax_px": motion.median_parallax_px,
                 "zoom_ratio": zoom_ratio, **consistent}
    reporter.progress("camera", n, n, "rotation")
    return est


def _static_estimate(n, K, focal_source, start) -> CameraEstimate:
    est = CameraEstimate(R=np.tile(np.eye(3), (n, 1, 1)), t=np.zeros((n, 3)), intrinsics=np.asarray(K, float),
                         valid=np.ones(n, bool), start=start, static=True, focal_source=focal_source,
                         keyframes=[start])
    est.warnings.append("static camera: the image never moved enough to map; identity poses (as TRAM does)")
    return est
