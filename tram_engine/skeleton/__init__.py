"""The SMPL kinematic tree: joint names, parents, forward kinematics, rest skeletons (numpy)."""

from .smpl_tree import (
    ABOVE_SOLE,
    TEMPLATE_LEG_LENGTH,
    SMPL_JOINT_NAMES,
    SMPL_PARENTS,
    NUM_JOINTS,
    LEFT_FOOT_JOINTS,
    RIGHT_FOOT_JOINTS,
    forward_kinematics,
    frame_runs,
    local_from_global,
    template_rest_joints,
)

__all__ = [
    "ABOVE_SOLE", "TEMPLATE_LEG_LENGTH",
    "SMPL_JOINT_NAMES", "SMPL_PARENTS", "NUM_JOINTS", "LEFT_FOOT_JOINTS", "RIGHT_FOOT_JOINTS",
    "forward_kinematics", "frame_runs", "local_from_global", "template_rest_joints",
]
