"""The keyframes' COLMAP map: features and matches extracted once, mapped with any focal length
(GLOMAP's global mapper, COLMAP's incremental one as the fallback), the focal search over several
starts, and the checks that say whether a map is sound (all keyframes, no split, a plausible error).
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import cv2
import numpy as np

INIT_MIN_TRI_ANGLE_DEG = 4.0
# The starts are tried on a spread-out subset of the keyframes (every k-th, at most this many), which
# maps several times faster than all of them and sees the same parallax; the map of all keyframes
# is then made once, refining the focal from the subset's value.
SEARCH_KEYFRAMES = 30


class KeyframeMap:
    """Features and matches of the keyframes, extracted once; mapped with any focal length."""

    def __init__(self, pycolmap, work: Path, images, masks, keyframes, K_small, options):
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


def search_focal(kmap: KeyframeMap, size_small, keyframe_names=None, max_keyframes: int | None = SEARCH_KEYFRAMES,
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
        focal = pinhole_params(next(iter(rec.cameras.values())))[0]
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


def map_key(rec, wanted: int, reference: float | None = None):
    """Ranks maps, smaller first: most of the keyframes, then undistorted, no jump, more keyframes,
    error. reference: the lowest error of a global map of these keyframes, the data's noise level."""
    if rec is None:
        return (True, True, True, 0, np.inf)
    err, registered = rec.compute_mean_reprojection_error(), rec.num_reg_images()
    distorted = err > MAX_REPROJECTION_PX or (reference is not None and err > DISTORTED_OVER_GLOBAL * reference)
    return (registered < 0.9 * wanted, distorted, path_jump(rec) > PATH_JUMP_RATIO, -registered, err)


def map_is_sound(rec, wanted: int, reference: float | None = None) -> bool:
    """Every keyframe registered, not distorted, no jump."""
    return map_key(rec, wanted, reference)[:4] == (False, False, False, -wanted)


def _reference_error(made, wanted: int) -> float | None:
    errors = [r.compute_mean_reprojection_error() for r, name in made
              if name == "global" and r is not None and r.num_reg_images() >= 0.9 * wanted]
    return min(errors) if errors else None


def map_keyframes(kmap: KeyframeMap, K_small, refine_focal: bool = False, mapper: str = "global",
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
        best, best_mapper = min(made, key=lambda m: map_key(m[0], wanted, reference))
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


def pinhole_params(camera):
    p = np.asarray(camera.params, dtype=np.float64)
    if len(p) == 3:       # SIMPLE_PINHOLE f, cx, cy
        p = np.array([p[0], p[0], p[1], p[2]])
    return p[0], p[1], p[2] - COLMAP_PIXEL_OFFSET, p[3] - COLMAP_PIXEL_OFFSET


def keyframe_poses(rec, keyframes, n):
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
