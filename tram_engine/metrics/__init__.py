"""Accuracy metrics (a library; `tram eval-traj` is a thin CLI over it)."""

from .trajectory import (
    Trajectory,
    read_trajectory,
    write_tum,
    associate,
    align_trajectory,
    absolute_trajectory_error,
    error_statistics,
)

__all__ = ["Trajectory", "read_trajectory", "write_tum", "associate", "align_trajectory",
           "absolute_trajectory_error", "error_statistics"]
