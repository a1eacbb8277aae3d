"""How well the camera's motion measures the focal length, and a plausible lens where it does not.

The final map is bundle-adjusted again with the focal held at factors of the one found (the same
observations, each factor warm-started from its neighbour nearer 1), and each median reprojection
error kept. On the rendered walk-along, whose camera turns as it walks, holding the focal 10% off
costs 9-16% of error and 20-25% off 36-58%. A camera that only slides (a critical motion: no
rotation, no focal) or films a shallow scene from afar gives a flat profile: the real phalp clip
reprojects within 5% from 0.6x to 1.4x its focal (87-132 degrees across). There the focal is the
lens prior's to choose, not the map's.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .keyframe_map import pinhole_params

PROFILE_FACTORS = (0.6, 0.7, 0.8, 0.9, 1.1, 1.25, 1.4, 1.6)   # and 1, the map's own focal
TOLERANCE = 0.05          # a focal whose map reprojects this much worse than the best is still consistent
MAX_PROFILE_POINTS = 3000
LOOSE_RATIO = 1.4         # a consistent range wider than this (high / low) leaves the focal to the prior


@dataclass
class FocalProfile:
    focal: float                                   # the map's focal, processing pixels
    errors: dict = field(default_factory=dict)     # factor -> median reprojection error (px)
    thinned: object = None                         # the thinned map at factor 1, adjusted with the focal held

    def consistent(self, tolerance: float = TOLERANCE) -> tuple[float, float, bool, bool]:
        """(low, high) factors around 1 whose error is within `tolerance` of the best, and whether
        each end is open (the range reaches the profile's last factor on that side)."""
        best = min(self.errors.values())
        ok = {g: e <= (1 + tolerance) * best for g, e in self.errors.items()}
        below = [g for g in sorted(self.errors) if g <= 1.0][::-1]
        above = [g for g in sorted(self.errors) if g >= 1.0]
        low = high = 1.0
        for g in below:
            if not ok[g]:
                break
            low = g
        for g in above:
            if not ok[g]:
                break
            high = g
        return low, high, low == below[-1], high == above[-1]

    def loose(self, tolerance: float = TOLERANCE) -> bool:
        low, high, _, _ = self.consistent(tolerance)
        return high / low > LOOSE_RATIO


def _set_focal(rec, focal: float) -> None:
    for camera in rec.cameras.values():
        params = np.array(camera.params, dtype=np.float64)
        params[:1 if camera.model.name.startswith("SIMPLE") else 2] = focal
        camera.params = params


def _held_adjustment(pycolmap, rec, threads: int) -> None:
    options = pycolmap.BundleAdjustmentOptions()
    options.refine_focal_length = False
    options.refine_principal_point = False
    options.refine_extra_params = False
    options.ceres.use_gpu = False
    options.ceres.solver_options.num_threads = threads
    options.ceres.solver_options.max_num_iterations = 25     # warm-started: a few steps from its neighbour
    options.print_summary = False
    # Held at a wrong focal, a few points near the cameras' plane run off to infinity under plain
    # least squares (the rendered orbit, 1.1x): a robust loss keeps them from taking the poses along.
    options.ceres.loss_function_type = pycolmap.LossFunctionType.CAUCHY
    pycolmap.bundle_adjustment(rec, options)
    rec.update_point_3d_errors()


def _error(rec) -> float:
    """The median of the points' mean reprojection errors (px): a point run off does not decide it."""
    errors = [p.error for p in rec.points3D.values()]
    return float(np.median(errors)) if errors else float("inf")


def profile_focal(pycolmap, rec, threads: int = 1, factors=PROFILE_FACTORS,
                  max_points: int = MAX_PROFILE_POINTS) -> FocalProfile:
    """The map's error with the focal held at each factor, outward from 1 on each side until one is
    out of tolerance (rec itself is left as it was), on a copy of the map thinned to at most
    `max_points` points, evenly by id: the profile's shape needs no more (the rendered orbit's
    full map took 52 s)."""
    focal = pinhole_params(next(iter(rec.cameras.values())))[0]
    profile = FocalProfile(focal)
    centre = pycolmap.Reconstruction(rec)
    ids = sorted(centre.points3D)
    step = -(-len(ids) // max_points)
    for k, pid in enumerate(ids):
        if k % step:
            centre.delete_point3D(pid)
    _held_adjustment(pycolmap, centre, threads)
    profile.errors[1.0], profile.thinned = _error(centre), centre
    for side in (sorted(g for g in factors if g < 1.0)[::-1], sorted(g for g in factors if g > 1.0)):
        current = centre
        for g in side:
            current = pycolmap.Reconstruction(current)
            _set_focal(current, g * focal)
            _held_adjustment(pycolmap, current, threads)
            profile.errors[g] = _error(current)
            if profile.errors[g] > (1 + TOLERANCE) * min(profile.errors.values()):
                break
    return profile


def held_map(pycolmap, rec, focal: float, threads: int = 1):
    """A copy of the whole map bundle-adjusted with the focal held at `focal`, and its error."""
    held = pycolmap.Reconstruction(rec)
    _set_focal(held, focal)
    _held_adjustment(pycolmap, held, threads)
    return held, _error(held)


def plausible_factor(profile: FocalProfile, long_side: float, fov_long_deg: tuple,
                     tolerance: float = TOLERANCE) -> float | None:
    """Where the profile is loose and its focal gives an implausible field of view (across the long
    side), the factor that brings it to the nearest plausible bound; None when nothing needs moving."""
    if not profile.loose(tolerance):
        return None
    fov = np.degrees(2 * np.arctan(0.5 * long_side / profile.focal))
    lo, hi = fov_long_deg
    if lo <= fov <= hi:
        return None
    bound = hi if fov > hi else lo
    return float(0.5 * long_side / np.tan(np.radians(bound) / 2) / profile.focal)
