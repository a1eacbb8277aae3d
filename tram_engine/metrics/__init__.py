"""Accuracy metrics (a library; `tram eval-traj` is a thin CLI over it)."""

from .camera import ate, ate_s, camera_metrics, relative_rotation_error, scale_error_percent
from .human import (
    accel_error, contact_precision_recall, erve, foot_sliding, human_metrics, jitter, mpjpe, pa_mpjpe, pve, rte,
    w_mpjpe, wa_mpjpe,
)
from .trajectory import (
    Trajectory,
    read_trajectory,
    write_tum,
    associate,
    align_trajectory,
    absolute_trajectory_error,
    error_statistics,
)

__all__ = ["ate", "ate_s", "camera_metrics", "relative_rotation_error", "scale_error_percent", "accel_error",
           "contact_precision_recall", "erve", "foot_sliding", "human_metrics", "jitter", "mpjpe", "pa_mpjpe", "pve",
           "rte", "w_mpjpe", "wa_mpjpe", "Trajectory", "read_trajectory", "write_tum", "associate", "align_trajectory",
           "absolute_trajectory_error", "error_statistics"]
