"""Rotations, rigid and similarity transforms, alignment (numpy; torch twins in `torch_ops`)."""

from .rotations import (
    axis_angle_to_matrix,
    matrix_to_axis_angle,
    quat_to_matrix,
    matrix_to_quat,
    quat_continuous,
    rot6d_to_matrix,
    matrix_to_rot6d,
    rotation_angle,
    orthonormalize,
    rx,
    ry,
    rz,
)
from .transforms import (
    se3_matrix,
    se3_inverse,
    apply_transform,
    umeyama,
    Sim3,
)

__all__ = [
    "axis_angle_to_matrix", "matrix_to_axis_angle", "quat_to_matrix", "matrix_to_quat",
    "quat_continuous", "rot6d_to_matrix", "matrix_to_rot6d", "rotation_angle", "orthonormalize",
    "rx", "ry", "rz", "se3_matrix", "se3_inverse", "apply_transform", "umeyama", "Sim3",
]
