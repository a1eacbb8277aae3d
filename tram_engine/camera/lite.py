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
from .keyframes import select_keyframes
from .overlay import screen_fixed_mask
from .rotation import ZOOM_FACTOR, analyse, chain_rotations, focal_from_homographies

log = logging.getLogger(__name__)

PROCESS_WIDTH = 640          # frames are mapped at most this wide
MASK_DILATION_PX = 4         # at the processing size
MIN_PNP_POINTS = 12
INIT_MIN_TRI_ANGLE_DEG = 4.0
# The starts are tried on a spread-out subset of the keyframes (every k-th, at most this many), which
# maps several times faster than all of them and sees the same parallax; the map of all keyframes
# is then made once, refining the focal from the subset's value.
SEARCH_KEYFRAMES = 30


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
            est.start, est.image_size = start, (W0, H0)
            est.stats.update(seconds_total=time.perf_counter() - t0, process_scale=scale, overlay_share=overlay_share,
                             focal_px=float(est.intrinsics[0]))
            return est
        if search:
            kf = densify_keyframes(kf, MIN_SEARCH_KEYFRAMES)
        reporter.progress("camera", 0, n, f"{len(kf)} keyframes")
        K_small = K0 * scale
        kmap = _KeyframeMap(pycolmap, work, images, small_masks, kf, K_small, options)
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
            refined = _pinhole_params(next(iter(rec.cameras.values())))[0] if rec is not None else K_small[0]
            if search and abs(refined / K_small[0] - 1) > MAX_FINAL_FOCAL_CHANGE:
                # Refining on every keyframe ran away from the search's focal (a few keyframes, little
                # parallax): hold the search's value instead.
                rec, mapper, more, reference = map_keyframes(kmap, K_small, mapper=options.mapper, seed=options.seed)
                maps += more
        if search and rec is not None:
            final = _pinhole_params(next(iter(rec.cameras.values())))[0]
            if rec is not searched:
                focal_trials.append((K_small[0], final, rec.compute_mean_reprojection_error()))
            reporter.progress("camera", 0, n, f"focal {final / scale:.0f} px")
        t_map = time.perf_counter()
        if rec is None or rec.num_reg_images() < 2:
            raise RuntimeError("the camera could not be reconstructed: too little texture or parallax outside the "
                               "person masks (try --focal, or check the masks)")
        cam = next(iter(rec.cameras.values()))
        fx_s, fy_s, cx_s, cy_s = _pinhole_params(cam)
        K_small = np.array([fx_s, fy_s, cx_s, cy_s])
        R_cw, t_cw, measured, kf_obs = _keyframe_poses(rec, kf, n)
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
        _, distorted, jumps, *_ = _map_key(rec, len(kf), reference)
        if distorted:
            est.warnings.append(f"the camera map reprojects at {rec.compute_mean_reprojection_error():.2f} px after "
                                f"{maps} tries, more than a sound map would: the trajectory may be distorted")
        if jumps:
            est.warnings.append(f"the camera path jumps between two keyframes after {maps} tries: the map may be "
                                "split there")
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
        }
        reporter.progress("camera", n, n, "done")
        return est
    finally:
        if own_dir:
            shutil.rmtree(work, ignore_errors=True)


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


class _KeyframeMap:
    """Features and matches of the keyframes, extracted once; mapped with any focal length."""

    def __init__(self, pycolmap, work: Path, images, masks, keyframes, K_small, options: LiteOptions):
        self.pycolmap, self.work, self.options = pycolmap, work, options
        self.kf_dir = work / "keyframes"
        mask_dir = work / "kf_masks"
        for d in (self.kf_dir, mask_dir):
            shutil.rmtree(d, ignore_errors=True)
            d.mkdir(parents=True)
        for f in keyframes:
            name = images[f]
            _link_or_copy(work / "images" / name, self.kf_dir / name)
            if masks is not None:
                # COLMAP: black (0) = no features there.
                cv2.imwrite(str(mask_dir / f"{name}.png"), np.where(masks[f] > 0, 0, 255).astype(np.uint8))
        self.db = work / "database.db"
        if self.db.exists():
            self.db.unlink()
        pycolmap.set_random_seed(options.seed)
        reader = pycolmap.ImageReaderOptions()
        # Square pixels unless the user's intrinsics say otherwise: a free fy let bundle adjustment
        # return fx/fy = 928/2141 on real footage.
        self.square = abs(K_small[0] - K_small[1]) < 1e-9 * K_small[0]
        reader.camera_model = "SIMPLE_PINHOLE" if self.square else "PINHOLE"
        reader.camera_params = ",".join(str(v) for v in _to_colmap(K_small, self.square))
        if masks is not None:
            reader.mask_path = str(mask_dir)
        ext = pycolmap.FeatureExtractionOptions()
        ext.num_threads = options.threads
        ext.use_gpu = False
        ext.sift.max_num_features = options.max_features
        pycolmap.extract_features(self.db, self.kf_dir, camera_mode=pycolmap.CameraMode.SINGLE,
                                  reader_options=reader, extraction_options=ext, device=pycolmap.Device.cpu)
        mopt = pycolmap.FeatureMatchingOptions()
        mopt.num_threads = options.threads
        mopt.use_gpu = False
        popt = pycolmap.SequentialPairingOptions()
        popt.overlap = options.overlap
        popt.quadratic_overlap = True     # pairs at 1, 2, 4, 8... keyframes apart (the focal search relies on it)
        popt.loop_detection = False
        pycolmap.match_sequential(self.db, matching_options=mopt, pairing_options=popt, device=pycolmap.Device.cpu)
        self.keyframes = list(keyframes)
        self.runs = 0

    def map(self, K_small, refine_focal: bool = False, seed: int | None = None, keyframes=None,
            mapper: str = "global"):
        """Map with the camera set to K_small (of the given keyframe names only, when given), by
        `mapper` ("incremental" or "global"); the largest model or None."""
        pycolmap = self.pycolmap
        db = pycolmap.Database.open(str(self.db))
        try:
            camera = db.read_all_cameras()[0]
            camera.params = _to_colmap(K_small, self.square)
            db.update_camera(camera)
        finally:
            db.close()
        out = self.work / f"sparse{self.runs}"
        self.runs += 1
        out.mkdir(parents=True, exist_ok=True)
        seed = self.options.seed if seed is None else seed
        if mapper == "global":
            opt = pycolmap.GlobalPipelineOptions()
            opt.num_threads = opt.mapper.num_threads = self.options.threads
            opt.random_seed = opt.mapper.random_seed = seed
            opt.min_model_size = 3
            opt.mapper.global_positioning.use_gpu = False
            ba = opt.mapper.bundle_adjustment
            ba.refine_focal_length = refine_focal
            ba.refine_principal_point = False
            ba.refine_extra_params = False
            ba.ceres.use_gpu = False
            if keyframes is not None:
                opt.image_names = list(keyframes)
            recs = pycolmap.global_mapping(self.db, self.kf_dir, out, options=opt)
        elif mapper == "incremental":
            inc = pycolmap.IncrementalPipelineOptions()
            inc.num_threads = self.options.threads
            inc.random_seed = seed
            inc.ba_refine_focal_length = refine_focal
            inc.ba_refine_principal_point = False
            inc.ba_refine_extra_params = False
            inc.min_model_size = 3
            # Video keyframes are close together: accept a smaller angle for the initial pair than photo
            # collections need (COLMAP's default is 16 degrees).
            inc.mapper.init_min_tri_angle = INIT_MIN_TRI_ANGLE_DEG
            if keyframes is not None:
                inc.image_names = list(keyframes)
            recs = pycolmap.incremental_mapping(self.db, self.kf_dir, out, options=inc)
        else:
            raise ValueError(f"unknown mapper {mapper!r}; choose global or incremental")
        if not recs:
            return None
        return max(recs.values(), key=lambda r: r.num_reg_images())


# The focal search needs views: on a rendered 48-frame walk-along, 7 motion-selected keyframes
# leave the focal loose (268 px for 288, 0.28 px error); 16 give 283.5 px, every 3rd frame 289.5 px.
MIN_SEARCH_KEYFRAMES = 16


def densify_keyframes(keyframes, minimum: int = MIN_SEARCH_KEYFRAMES) -> list:
    """The keyframes with frames added in the middle of the longest gaps until there are `minimum`
    (or every frame in between)."""
    kf = sorted(keyframes)
    while len(kf) < minimum:
        gaps = np.diff(kf)
        i = int(np.argmax(gaps))      # the first longest gap: the same keyframes every run
        if gaps[i] < 2:
            break
        kf.insert(i + 1, kf[i] + int(gaps[i]) // 2)
    return kf


# Starting focal lengths for the search, as multiples of max(W, H) (horizontal fields of view
# from about 35 to 85 degrees), the likeliest first: phone and action-camera video is near 1.1.
FOCAL_STARTS = (1.1, 0.8, 1.5, 0.55)
# Focal lengths the search accepts, as multiples of max(W, H): horizontal fields of view from about
# 14 to 127 degrees.
FOCAL_RANGE = (0.25, 4.0)


def search_focal(kmap: "_KeyframeMap", size_small, keyframe_names=None, max_keyframes: int | None = SEARCH_KEYFRAMES,
                 all_starts: bool = False, mapper: str = "global"):
    """Focal length when none is given: bundle adjustment refines it, started from several values.

    TRAM searches candidates by reprojection error with each focal held fixed (tram-facts.md 1.5).
    With COLMAP, held-fixed candidates score unreliably (the mapper drops the observations a wrong
    focal cannot explain), but letting BA refine the focal from a few starts converges to the same
    value from any start near enough; a start that stalls ends with a clearly higher error (on the
    rendered walk-along the global mapper finds the focal from all four starts, the incremental
    mapper from one, stalling at twice the focal from the others). So: the run that registers the
    most keyframes with the lowest reprojection error wins, and the search stops at the first start
    that maps nearly every keyframe of the subset with a good error and no jump.
    max_keyframes None searches on all keyframes; all_starts tries every start (the slower search
    this one replaced, kept as the benchmark's baseline). With a subset, the caller maps all
    keyframes from the focal found, refining it once more.
    Returns (the focal, or None when no start mapped; the trials as (start, final, error); the best
    map when the search mapped all keyframes, else None).
    """
    w, h = size_small
    names = list(keyframe_names) if keyframe_names is not None else None
    subset = None
    if names is not None and max_keyframes is not None and len(names) > max_keyframes:
        # A power of two: sequential matching pairs each keyframe with the next 1, 2, 4, 8... (COLMAP's
        # quadratic overlap), so only such a stride keeps the subset's keyframes matched to each other.
        stride = 2 ** int(np.ceil(np.log2(len(names) / max_keyframes)))
        subset = names[::stride]
    trials, best, best_focal, best_key = [], None, None, None
    for g in FOCAL_STARTS:
        start = g * max(w, h)
        rec = kmap.map([start, start, w / 2.0, h / 2.0], refine_focal=True, keyframes=subset, mapper=mapper)
        if rec is None:
            trials.append((start, None, None))
            continue
        focal = _pinhole_params(next(iter(rec.cameras.values())))[0]
        err = rec.compute_mean_reprojection_error()
        trials.append((start, focal, err))
        if not FOCAL_RANGE[0] <= focal / max(w, h) <= FOCAL_RANGE[1]:
            continue      # ran off to a near-orthographic or fisheye focal: little parallax, not a lens
        key = (-rec.num_reg_images(), err)
        if best_key is None or key < best_key:
            best, best_focal, best_key = rec, focal, key
        wanted = len(subset) if subset is not None else (len(names) if names is not None else 0)
        if not all_starts and err <= GOOD_START_REPROJECTION_PX and rec.num_reg_images() >= 0.9 * wanted \
                and path_jump(rec) <= PATH_JUMP_RATIO:
            break
    return best_focal, trials, (best if subset is None else None)


# The focal search stops at the first start whose map reprojects at most this well (about 0.3 px
# on rendered video; a start that stalls ends near 1 px).
GOOD_START_REPROJECTION_PX = 0.6
# No sound map reprojects worse than this (real video: 0.6-0.7 px, rendered: about 0.3 px).
MAX_REPROJECTION_PX = 1.5
# An incremental map of the same keyframes this much worse than a global one is bent (a bad initial
# pair that bundle adjustment cannot undo: 0.57-1.14 px against 0.3-0.45 px for the global map).
DISTORTED_OVER_GLOBAL = 1.5
# A video camera's speed changes smoothly; a global map split at one keyframe pair shows one step
# 10-40x longer than the steps around it while reprojecting as well as a good map.
PATH_JUMP_RATIO = 4.0


def path_jump(rec) -> float:
    """Largest ratio of a keyframe step's speed (distance per frame) to the median speed of the
    three steps on either side of it; 1 for a steady camera, 0 for a map too short to tell."""
    centres = []
    for im in rec.images.values():
        if im.has_pose:
            T = im.cam_from_world()
            R = np.asarray(T.rotation.matrix())
            centres.append((int(Path(im.name).stem), -R.T @ np.asarray(T.translation)))
    if len(centres) < 4:
        return 0.0
    centres.sort(key=lambda fc: fc[0])
    frames = np.array([f for f, _ in centres], dtype=np.float64)
    C = np.array([c for _, c in centres])
    speed = np.linalg.norm(np.diff(C, axis=0), axis=1) / np.diff(frames)
    floor = 0.05 * np.median(speed) + 1e-12      # a camera standing still is no reason to flag a step
    worst = 0.0
    for i, v in enumerate(speed):
        around = np.concatenate([speed[max(0, i - 3):i], speed[i + 1:i + 4]])
        worst = max(worst, v / max(float(np.median(around)), floor))
    return worst


# Mapping attempts at most: global, incremental, then each again from another seed. A map that
# fails its checks from one seed may pass from another.
MAP_ATTEMPTS = 4


# The final map refines the search's focal once more; a larger change than this is a runaway.
MAX_FINAL_FOCAL_CHANGE = 0.1


def _map_key(rec, wanted: int, reference: float | None = None):
    """Ranks maps, smaller first: most of the keyframes, then undistorted, no jump, more keyframes,
    error. reference: the lowest error of a global map of these keyframes, the data's noise level."""
    if rec is None:
        return (True, True, True, 0, np.inf)
    err, registered = rec.compute_mean_reprojection_error(), rec.num_reg_images()
    distorted = err > MAX_REPROJECTION_PX or (reference is not None and err > DISTORTED_OVER_GLOBAL * reference)
    return (registered < 0.9 * wanted, distorted, path_jump(rec) > PATH_JUMP_RATIO, -registered, err)


def map_is_sound(rec, wanted: int, reference: float | None = None) -> bool:
    """Every keyframe registered, not distorted, no jump."""
    return _map_key(rec, wanted, reference)[:4] == (False, False, False, -wanted)


def _reference_error(made, wanted: int) -> float | None:
    errors = [r.compute_mean_reprojection_error() for r, name in made
              if name == "global" and r is not None and r.num_reg_images() >= 0.9 * wanted]
    return min(errors) if errors else None


def map_keyframes(kmap: "_KeyframeMap", K_small, refine_focal: bool = False, mapper: str = "global",
                  seed: int = 0):
    """All keyframes. Global mapping (rotation averaging, then positions) has no initial pair to get
    wrong, and the incremental mapper's distorted maps on rendered video (0.4 m off at about 1 px)
    come from one; but a global map can split at one keyframe pair and rejoin there with a jump.
    While the map looks wrong (fewer keyframes, a jump, an error far above MAX_REPROJECTION_PX, or
    an incremental map reprojecting much worse than a global one), the mappers take turns, up to
    MAP_ATTEMPTS maps, and the best is kept. mapper "incremental" runs that one alone.
    Returns (map or None, the mapper that made it, the maps made, the reference error or None)."""
    wanted = len(kmap.keyframes)
    turns = ["incremental"] if mapper == "incremental" else ["global", "incremental"] * (MAP_ATTEMPTS // 2)
    made = []
    for attempt, name in enumerate(turns):
        made.append((kmap.map(K_small, refine_focal=refine_focal, mapper=name, seed=seed + 1000 * (attempt // 2)),
                     name))
        reference = _reference_error(made, wanted)
        best, best_mapper = min(made, key=lambda m: _map_key(m[0], wanted, reference))
        if map_is_sound(best, wanted, reference):
            break
    return best, best_mapper, len(made), reference


def _link_or_copy(src: Path, dst: Path) -> None:
    try:
        os.link(src, dst)
    except OSError:  # filesystems without hard links
        shutil.copy(src, dst)


# COLMAP puts pixel centres at +0.5 (the top-left pixel spans [0, 1]); OpenCV and the result file
# put them at integers. Principal points and keypoints shift by this much between the two.
COLMAP_PIXEL_OFFSET = 0.5


def _to_colmap(K, square: bool) -> list:
    fx, fy, cx, cy = (float(v) for v in K)
    centre = [cx + COLMAP_PIXEL_OFFSET, cy + COLMAP_PIXEL_OFFSET]
    return [fx, *centre] if square else [fx, fy, *centre]


def _pinhole_params(camera):
    p = np.asarray(camera.params, dtype=np.float64)
    if len(p) == 3:       # SIMPLE_PINHOLE f, cx, cy
        p = np.array([p[0], p[0], p[1], p[2]])
    return p[0], p[1], p[2] - COLMAP_PIXEL_OFFSET, p[3] - COLMAP_PIXEL_OFFSET


def _keyframe_poses(rec, keyframes, n):
    R_cw = np.tile(np.eye(3), (n, 1, 1))
    t_cw = np.zeros((n, 3))
    measured = np.zeros(n, bool)
    observations = {}
    by_name = {im.name: im for im in rec.images.values() if im.has_pose}
    for f in keyframes:
        im = by_name.get(f"{f:06d}.jpg")
        if im is None:
            continue
        T = im.cam_from_world()
        R_cw[f] = np.asarray(T.rotation.matrix())
        t_cw[f] = np.asarray(T.translation)
        measured[f] = True
        uv, xyz = [], []
        for p2 in im.points2D:
            if p2.has_point3D():
                uv.append(np.asarray(p2.xy) - COLMAP_PIXEL_OFFSET)
                xyz.append(rec.points3D[p2.point3D_id].xyz)
        if uv:
            observations[f] = (np.array(uv, dtype=np.float64), np.array(xyz, dtype=np.float64))
    return R_cw, t_cw, measured, observations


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
    warnings = []
    if search:
        f = focal_from_homographies([p.H for p in motion.pairs], (w, h))
        if f is None:
            warnings.append("the camera turns too little to measure its focal length: TRAM's default "
                            f"(max(W, H), a {np.degrees(2 * np.arctan(0.5 * w / K_small[0])):.0f} deg field of view) "
                            "is used; give --focal if you know it")
            focal_source = "default"
        else:
            K_small = np.array([f, f, w / 2.0, h / 2.0])
            focal_source = "estimated:rotation"
    K = np.array([[K_small[0], 0, K_small[2]], [0, K_small[1], K_small[3]], [0, 0, 1.0]])
    fixed, zoomed, zoom, measured = chain_rotations(grays, masks, K, keyframes, reporter)
    zoom_ratio = float(zoom.max() / zoom.min())
    zooming = zoom_ratio > ZOOM_FACTOR
    if zooming:
        warnings.append(f"the focal length changes over the clip (a zoom, {zoom_ratio:.2f}x from shortest to longest): "
                        "the rotations follow it, the result keeps the first frame's focal")
    warnings.append("the camera mostly rotates (no parallax in the background): solved as a rotation about a "
                    "fixed centre")
    invalid = int(np.count_nonzero(~measured))
    if invalid:
        warnings.append(f"{invalid} of {n} frames could not be registered and hold the previous frame's rotation")
    est = CameraEstimate(R=zoomed if zooming else fixed, t=np.zeros((n, 3)), intrinsics=np.asarray(K_small, float),
                         valid=measured, focal_source=focal_source, keyframes=[0], warnings=warnings)
    est.stats = {"motion_class": "rotation+zoom" if zooming else "rotation", "frames": n,
                 "rotation_share": motion.rotation_share, "parallax_px": motion.median_parallax_px,
                 "zoom_ratio": zoom_ratio, "focal_ratio_per_frame": zoom.tolist() if zooming else None}
    reporter.progress("camera", n, n, "rotation")
    return est


def _static_estimate(n, K, focal_source, start) -> CameraEstimate:
    est = CameraEstimate(R=np.tile(np.eye(3), (n, 1, 1)), t=np.zeros((n, 3)), intrinsics=np.asarray(K, float),
                         valid=np.ones(n, bool), start=start, static=True, focal_source=focal_source,
                         keyframes=[start])
    est.warnings.append("static camera: the image never moved enough to map; identity poses (as TRAM does)")
    return est
