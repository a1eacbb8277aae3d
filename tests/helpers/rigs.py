"""Test rigs with other bone conventions than the take armature (bpy only)."""

from __future__ import annotations

import bpy
import numpy as np
from mathutils import Matrix

from tram_engine.conventions import A_YUP
from tram_engine.geometry import axis_angle_to_matrix
from tram_engine.skeleton import SMPL_JOINT_NAMES, SMPL_PARENTS, template_rest_joints

MIXAMO = {
    "pelvis": "Hips", "spine1": "Spine", "spine2": "Spine1", "spine3": "Spine2", "neck": "Neck", "head": "Head",
    "left_hip": "LeftUpLeg", "left_knee": "LeftLeg", "left_ankle": "LeftFoot", "left_foot": "LeftToeBase",
    "right_hip": "RightUpLeg", "right_knee": "RightLeg", "right_ankle": "RightFoot", "right_foot": "RightToeBase",
    "left_collar": "LeftShoulder", "left_shoulder": "LeftArm", "left_elbow": "LeftForeArm",
    "left_wrist": "LeftHand", "left_hand": "LeftHandMiddle1",
    "right_collar": "RightShoulder", "right_shoulder": "RightArm", "right_elbow": "RightForeArm",
    "right_wrist": "RightHand", "right_hand": "RightHandMiddle1",
}


MIXAMO_NAMES = [MIXAMO[n] for n in SMPL_JOINT_NAMES]
UE4_NAMES = ["pelvis", "thigh_l", "thigh_r", "spine_01", "calf_l", "calf_r", "spine_02", "foot_l", "foot_r", "spine_03",
             "ball_l", "ball_r", "neck_01", "clavicle_l", "clavicle_r", "head", "upperarm_l", "upperarm_r",
             "lowerarm_l", "lowerarm_r", "hand_l", "hand_r", "middle_01_l", "middle_01_r"]


def a_pose_joints(height=1.9, arm_drop_deg=40.0) -> np.ndarray:
    """SMPL-ordered rest joints (Y up) of a taller person with the arms lowered into an A-pose."""
    J = template_rest_joints(height)
    J[[4, 5, 7, 8, 10, 11]] *= [1.0, 1.08, 1.0]                   # longer legs than SMPL's proportions
    for side, sign in (((16, 18, 20, 22), 1.0), ((17, 19, 21, 23), -1.0)):
        R = axis_angle_to_matrix(np.array([0.0, 0.0, -sign * np.radians(arm_drop_deg)]))
        pivot = J[side[0]].copy()
        for j in side:
            J[j] = pivot + R @ (J[j] - pivot)
    return J


def build_rig(name, names, joints_yup, rng, prefix="mixamorig:", leaf_ends=True, centimetres=True,
              location=(0.0, 0.0, 0.0), root_bone=None):
    """An armature (bone names in SMPL joint order) whose bones sit on the given joints but point
    along random axes with random rolls, stored the way Mixamo FBX files arrive: Y-up centimetres
    under an object turned +90 degrees about X and scaled 0.01. root_bone: a bone at the
    origin above the pelvis, as game rigs have."""
    unit = 100.0 if centimetres else 1.0
    arm = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, arm)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    if centimetres:
        obj.rotation_euler = (np.pi / 2, 0.0, 0.0)
        obj.scale = (0.01, 0.01, 0.01)
        heads = joints_yup * unit
    else:
        heads = joints_yup @ A_YUP.T
    obj.location = location
    bpy.ops.object.mode_set(mode="EDIT")
    full = [prefix + n for n in names]
    for j, bone_name in enumerate(full):
        eb = arm.edit_bones.new(bone_name)
        direction = rng.normal(size=3)
        eb.head = tuple(heads[j])
        eb.tail = tuple(heads[j] + 0.08 * unit * direction / np.linalg.norm(direction))
        eb.roll = float(rng.uniform(-np.pi, np.pi))
    # Look bones up by name: adding edit bones can invalidate earlier EditBone references.
    for j, bone_name in enumerate(full):
        if SMPL_PARENTS[j] >= 0:
            arm.edit_bones[bone_name].parent = arm.edit_bones[full[SMPL_PARENTS[j]]]
    if root_bone:
        root = arm.edit_bones.new(root_bone)
        root.head, root.tail = (0.0, 0.0, 0.0), (0.0, 0.3 * unit, 0.0)
        arm.edit_bones[full[0]].parent = root
    if leaf_ends:
        end = arm.edit_bones.new(prefix + "HeadTop_End")
        end.head = tuple(heads[15] + ([0, 0.15 * unit, 0] if centimetres else [0, 0, 0.15]))
        end.tail = tuple(np.array(end.head) + [0.0, 0.0, 0.05 * unit])
        end.parent = arm.edit_bones[full[15]]
    bpy.ops.object.mode_set(mode="OBJECT")
    bpy.context.view_layer.update()
    return obj


def to_matrix(M) -> Matrix:
    return Matrix(np.asarray(M).tolist())
