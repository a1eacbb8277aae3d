"""The focal length in pixels from what a user knows of the lens: the focal in pixels, the horizontal
field of view, or the focal in millimetres. Millimetres alone are read as the 35 mm equivalent (what
phone specifications and EXIF's FocalLengthIn35mmFilm give), which maps the picture's diagonal to the
36 x 24 mm frame's; with the sensor's width they map the picture's width to it."""

from __future__ import annotations

import math

FULL_FRAME_DIAGONAL_MM = math.hypot(36.0, 24.0)
FOV_LIMITS_DEG = (1.0, 170.0)      # beyond 170 degrees no pinhole camera holds the picture


class LensError(ValueError):
    pass


def focal_pixels(width: int, height: int, focal: float | None = None, fov: float | None = None,
                 lens_mm: float | None = None, sensor_width_mm: float | None = None) -> float | None:
    """The focal in pixels of a width x height picture, or None when nothing is given (the camera stage
    estimates it). At most one of focal, fov and lens_mm; sensor_width_mm only with lens_mm."""
    given = [name for name, value in (("--focal", focal), ("--fov", fov), ("--lens", lens_mm)) if value is not None]
    if len(given) > 1:
        raise LensError(f"give one of {', '.join(given)}: each sets the focal length")
    if sensor_width_mm is not None and lens_mm is None:
        raise LensError("--sensor-width needs --lens (the focal length in mm)")
    if focal is not None:
        if not focal > 0:
            raise LensError(f"--focal {focal:g}: a focal length in pixels must be positive")
        return float(focal)
    if fov is not None:
        lo, hi = FOV_LIMITS_DEG
        if not lo <= fov <= hi:
            raise LensError(f"--fov {fov:g}: the horizontal field of view must be {lo:g}-{hi:g} degrees")
        return 0.5 * width / math.tan(math.radians(fov) / 2.0)
    if lens_mm is not None:
        if not lens_mm > 0:
            raise LensError(f"--lens {lens_mm:g}: a focal length in mm must be positive")
        if sensor_width_mm is None:
            return lens_mm * math.hypot(width, height) / FULL_FRAME_DIAGONAL_MM
        if not sensor_width_mm > 0:
            raise LensError(f"--sensor-width {sensor_width_mm:g}: a sensor width in mm must be positive")
        return lens_mm * width / sensor_width_mm
    return None
