"""Retargeting math on plain arrays (no bpy): rest-pose compensation, root scaling, and turning
world-space bone rotations back into pose channels of any bone hierarchy.

A rig is described by `Rig`: bone names, parent indices, rest matrices in armature space
(Blender's bone.matrix_local) and the object's world matrix. Poses are world matrices per frame.

Retargeting rule, per joint j mapped on both rigs (Rs/Rt world rotations, 0 = rest):
  Rt_j(t) = Rs_j(t) Rs_j(0)^T D_j Rt_j(0)
where D_j turns the target's rest limb (joint -> its mapped child joint) onto the source's rest
limb. At rest the target limb is aligned with the source's, and every frame after that the
target limb turns exactly as the source bone does: limb directions match whatever the bones'
own axes, rolls or the A-/T-pose of either rig.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._engine import geometry
from .maps import JOINTS, PARENTS

MAIN_CHILD = {"pelvis": "spine1", "spine3": "neck"}
# A second direction fixes the twist of joints whose limb direction alone leaves it free.
SECONDARY = {"pelvis": ("left_hip", "right_hip"), "spine3": ("left_shoulder", "right_shoulder")}
LEGS = (("left_hip", "left_knee", "left_ankle"), ("right_hip", "right_knee", "right_ankle"))
UP = np.array([0.0, 0.0, 1.0])


@dataclass
class Rig:
    names: list
    parents: list          # index of the parent bone, -1 for roots
    rest: np.ndarray       # (n,4,4) armature-space rest matrices
    world: np.ndarray      # (4,4) object matrix

    def index(self, name: str) -> int:
        return self.names.index(name)

    def order(self) -> list[int]:
        """Bone indices with every parent before its children."""
        depth = []
        for i in range(len(self.names)):
            d, p = 0, self.parents[i]
            while p >= 0:
                d, p = d + 1, self.parents[p]
            depth.append(d)
        return sorted(range(len(self.names)), key=lambda i: depth[i])

    def rest_world(self) -> np.ndarray:
        return self.world @ self.rest


def rotation_part(M: np.ndarray) -> np.ndarray:
    """The rotation of (...,3,3) matrices that may carry a uniform or per-axis scale."""
    R = np.asarray(M, dtype=np.float64)[..., :3, :3]
    return geometry.orthonormalize(R / np.linalg.norm(R, axis=-2, keepdims=True))


def min_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation turning direction a onto direction b (both (3,) or (...,3))."""
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    axis = np.cross(a, b)
    s = np.linalg.norm(axis, axis=-1, keepdims=True)
    c = np.sum(a * b, axis=-1, keepdims=True)
    angle = np.arctan2(s, c)
    # Opposite directions: any axis orthogonal to a will do.
    ortho = np.cross(a, np.where(np.abs(a[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]))
    axis = np.where(s > 1e-9, axis / np.maximum(s, 1e-12), ortho / np.linalg.norm(ortho, axis=-1, keepdims=True))
    return geometry.axis_angle_to_matrix(axis * angle)


def _frame(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    x = u / np.linalg.norm(u)
    z = np.cross(x, v)
    z /= np.linalg.norm(z)
    return np.stack([x, np.cross(z, x), z], axis=1)


def limb_child(joint: str, mapped) -> str | None:
    """The mapped joint a joint's limb points at: its main SMPL child, or further down that chain."""
    j = JOINTS.index(joint)
    while True:
        kids = [JOINTS[c] for c in range(len(JOINTS)) if PARENTS[c] == j]
        if not kids:
            return None
        nxt = MAIN_CHILD.get(JOINTS[j], kids[0])
        if nxt in mapped:
            return nxt
        j = JOINTS.index(nxt)


def rest_alignment(src_pos: dict, tgt_pos: dict) -> dict:
    """{joint: D_j}: rotations taking the target's rest limbs onto the source's (world space).
    A limb that has no length on either rig (CMU's LowerBack starts at the hips) is skipped for
    the next mapped joint down the chain."""
    common = [j for j in JOINTS if j in src_pos and j in tgt_pos]
    D = {}
    for joint in common:
        child = limb_child(joint, common)
        while child is not None and min(np.linalg.norm(src_pos[child] - src_pos[joint]),
                                        np.linalg.norm(tgt_pos[child] - tgt_pos[joint])) < 1e-6:
            child = limb_child(child, common)
        if child is None:
            p = PARENTS[JOINTS.index(joint)]
            while p >= 0 and JOINTS[p] not in D:
                p = PARENTS[p]
            D[joint] = D[JOINTS[p]] if p >= 0 else np.eye(3)
            continue
        us, ut = src_pos[child] - src_pos[joint], tgt_pos[child] - tgt_pos[joint]
        pair = SECONDARY.get(joint)
        if pair and all(k in common for k in pair):
            vs, vt = src_pos[pair[1]] - src_pos[pair[0]], tgt_pos[pair[1]] - tgt_pos[pair[0]]
            D[joint] = _frame(us, vs) @ _frame(ut, vt).T
        else:
            D[joint] = min_rotation(ut, us)
    return D


def leg_length(pos: dict) -> float:
    """Mean hip-knee-ankle length of the mapped legs at rest (0 when no leg is mapped)."""
    lengths = [np.linalg.norm(pos[k] - pos[h]) + np.linalg.norm(pos[a] - pos[k])
               for h, k, a in LEGS if all(n in pos for n in (h, k, a))]
    return float(np.mean(lengths)) if lengths else 0.0


def root_positions(src_root: np.ndarray, src_rest_root: np.ndarray, tgt_rest_root: np.ndarray, scale: float,
                   in_place: bool = False) -> np.ndarray:
    """Target root positions (F,3), world: the source's motion about its rest spot on the floor
    (z = 0), scaled, put on the target's rest spot. In place: the root stays above that spot."""
    s_anchor = np.array([src_rest_root[0], src_rest_root[1], 0.0])
    t_anchor = np.array([tgt_rest_root[0], tgt_rest_root[1], 0.0])
    out = t_anchor + scale * (np.asarray(src_root, dtype=np.float64) - s_anchor)
    if in_place:
        out[:, :2] = t_anchor[:2]
    return out


def joint_rest(rig: Rig, mapping: dict) -> tuple[dict, dict]:
    """World rest head positions and rotations of the mapped bones: ({joint: (3,)}, {joint: (3,3)})."""
    W = rig.rest_world()
    pos = {j: W[rig.index(b), :3, 3] for j, b in mapping.items()}
    rot = {j: rotation_part(W[rig.index(b)]) for j, b in mapping.items()}
    return pos, rot


def retarget_world(src: Rig, src_map: dict, src_pose: np.ndarray, tgt: Rig, tgt_map: dict,
                   in_place: bool = False):
    """Target world rotations {bone index: (F,3,3)} and root (index, (F,3) world positions).

    src_pose: (F,n_src,4,4) world matrices of every source bone per frame."""
    common = [j for j in JOINTS if j in src_map and j in tgt_map]
    if "pelvis" not in common:
        raise ValueError("both bone maps need a 'pelvis' bone to retarget")
    s_pos, s_rot = joint_rest(src, {j: src_map[j] for j in common})
    t_pos, t_rot = joint_rest(tgt, {j: tgt_map[j] for j in common})
    D = rest_alignment(s_pos, t_pos)
    out = {}
    for j in common:
        Rs = rotation_part(src_pose[:, src.index(src_map[j])])
        C = s_rot[j].T @ D[j] @ t_rot[j]
        out[tgt.index(tgt_map[j])] = Rs @ C
    s_leg, t_leg = leg_length(s_pos), leg_length(t_pos)
    scale = t_leg / s_leg if s_leg > 0 and t_leg > 0 else 1.0
    src_root = src_pose[:, src.index(src_map["pelvis"]), :3, 3]
    root = root_positions(src_root, s_pos["pelvis"], t_pos["pelvis"], scale, in_place)
    return out, (tgt.index(tgt_map["pelvis"]), root), scale


def pose_channels(rig: Rig, world_rot: dict, root: tuple | None, frames: int):
    """Pose-bone local matrices (F,n,4,4) that give the bones in world_rot those world
    rotations and the root bone its world head position; other bones keep their rest pose."""
    W = np.asarray(rig.world, dtype=np.float64)
    W_inv = np.linalg.inv(W)
    W_rot = rotation_part(W)
    n = len(rig.names)
    rest = np.asarray(rig.rest, dtype=np.float64)
    rest_inv = np.linalg.inv(rest)
    A = np.empty((frames, n, 4, 4))      # armature-space pose matrices
    L = np.broadcast_to(np.eye(4), (frames, n, 4, 4)).copy()
    for b in rig.order():
        p = rig.parents[b]
        K = np.broadcast_to(rest[b], (frames, 4, 4)) if p < 0 else A[:, p] @ (rest_inv[p] @ rest[b])
        if b not in world_rot and not (root and root[0] == b):
            A[:, b] = K
            continue
        target = K.copy()
        if b in world_rot:
            target[:, :3, :3] = W_rot.T @ world_rot[b]
        if root and root[0] == b:
            target[:, :3, 3] = (np.c_[root[1], np.ones(frames)] @ W_inv.T)[:, :3]
        L[:, b] = np.linalg.solve(K, target)
        A[:, b] = target
    return L


def world_pose(rig: Rig, L: np.ndarray) -> np.ndarray:
    """Forward kinematics of pose-bone local matrices (F,n,4,4) -> world bone matrices."""
    rest = np.asarray(rig.rest, dtype=np.float64)
    rest_inv = np.linalg.inv(rest)
    A = np.empty_like(L)
    for b in rig.order():
        p = rig.parents[b]
        K = rest[b] if p < 0 else A[:, p] @ (rest_inv[p] @ rest[b])
        A[:, b] = K @ L[:, b]
    return rig.world @ A


def channels_from_local(L: np.ndarray):
    """(quaternions (F,n,4) w-first and continuous over frames, locations (F,n,3))."""
    q = geometry.matrix_to_quat(geometry.orthonormalize(L[..., :3, :3]))
    return geometry.quat_continuous(q, axis=0), L[..., :3, 3].copy()

