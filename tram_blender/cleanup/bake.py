"""Apply clean-up to an armature's motion as a new action (the old one is kept)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._engine import geometry
from ..retarget import bake as rbake
from ..retarget import solve
from ..scene.take_props import stored_contacts
from . import feet, filters

SIDES = (("left_hip", "left_knee", "left_ankle", "left_foot"), ("right_hip", "right_knee", "right_ankle", "right_foot"))


@dataclass
class CleanupOptions:
    foot_lock: bool = True
    blend_frames: int = 4            # frames to ease in and out of each lock
    filter_strength: float = 0.0     # 0 = off, 1 = heavy
    filter_method: str = "butterworth"
    floor_snap: bool = False
    floor: float = 0.0               # world z of the floor


def _heads(pose, index):
    return pose[:, index, :3, 3]


def cleanup(context, obj, options: CleanupOptions | None = None, contacts=None, name: str = ""):
    """Bake a cleaned copy of obj's current action into a new action on obj.
    contacts: (F,2) left/right per frame of the action, else the stored flags, else estimated.
    Returns (action, info dict)."""
    options = options or CleanupOptions()
    mapping = rbake.bone_map(obj)
    missing = [j for side in SIDES for j in side if j not in mapping]
    if options.foot_lock and missing:
        raise ValueError(f"{obj.name}: foot locking needs bones for {', '.join(missing)} in the bone map")
    source_action = obj.animation_data.action if obj.animation_data else None
    frames = rbake.action_frames(obj)
    fps = context.scene.render.fps / context.scene.render.fps_base
    rig = rbake.rig_of(obj)
    pose = rbake.sample_pose(context, obj, frames)
    n, F = len(rig.names), len(frames)
    root = rig.index(mapping["pelvis"])
    everything = range(n)
    if options.filter_strength > 0:
        L = solve.pose_channels(rig, {b: solve.rotation_part(pose[:, b]) for b in everything},
                                (root, _heads(pose, root)), F)
        quats, locs = solve.channels_from_local(L)
        quats = filters.smooth_quaternions(quats, fps, options.filter_strength, options.filter_method)
        L[..., :3, :3] = geometry.quat_to_matrix(quats)
        L[:, root, :3, 3] = filters.smooth_positions(locs[:, root], fps, options.filter_strength,
                                                     options.filter_method)
        pose = solve.world_pose(rig, L)
    world_rot = {b: solve.rotation_part(pose[:, b]) for b in everything}
    root_pos = _heads(pose, root).copy()
    rest_pos, _ = solve.joint_rest(rig, mapping)
    leg = solve.leg_length(rest_pos)
    idx = {j: rig.index(b) for j, b in mapping.items()}
    info = {"floor_shift": 0.0, "locked_frames": [0, 0]}
    if contacts is None:
        contacts = stored_contacts(obj, frames)
    if contacts is None and (options.foot_lock or options.floor_snap):
        ankles = np.stack([_heads(pose, idx[s[2]]) for s in SIDES], 1)
        toes = np.stack([_heads(pose, idx[s[3]]) for s in SIDES], 1)
        contacts = feet.estimate_contacts(ankles, toes, fps, leg, options.floor)
        info["contacts"] = "estimated"
    if options.floor_snap:
        ankles = np.stack([_heads(pose, idx[s[2]]) for s in SIDES], 1)
        toes = np.stack([_heads(pose, idx[s[3]]) for s in SIDES], 1)
        shift = feet.floor_offset(ankles, toes, contacts, leg, options.floor)
        pose = pose.copy()
        pose[:, :, 2, 3] += shift
        root_pos[:, 2] += shift
        info["floor_shift"] = shift
    if options.foot_lock:
        for s, (hip, knee, ankle, toe) in enumerate(SIDES):
            H, K, A, T = (_heads(pose, idx[j]) for j in (hip, knee, ankle, toe))
            ankle_to, weight = feet.pinned_targets(A, contacts[:, s], options.blend_frames)
            toe_to, _ = feet.pinned_targets(T, contacts[:, s], options.blend_frames)
            D1, D2, _ = feet.two_bone_ik(H, K, A, ankle_to)
            D3 = solve.min_rotation(T - A, toe_to - ankle_to)   # the foot's world turn, about the ankle
            world_rot[idx[hip]] = D1 @ world_rot[idx[hip]]
            world_rot[idx[knee]] = D2 @ D1 @ world_rot[idx[knee]]
            world_rot[idx[ankle]] = D3 @ world_rot[idx[ankle]]
            info["locked_frames"][s] = int(np.sum(weight >= 1.0))
    L = solve.pose_channels(rig, world_rot, (root, root_pos), F)
    base = source_action.name if source_action else obj.name
    action = rbake.write_pose_action(obj, name or f"{base}_clean", frames, L, list(everything), [root])
    action["tram_cleanup_of"] = base
    return action, info
