"""Blender side of retargeting: read rigs and poses, store bone maps on objects, bake actions."""

from __future__ import annotations

import bpy
import numpy as np

from ..scene.actions import ActionWriter
from ..scene.take_props import TAKE_PROP
from . import maps, solve

MAP_PROP = "tram_bone_map"
PRESET_PROP = "tram_bone_map_preset"


class TRAM_PG_bone_map_item(bpy.types.PropertyGroup):
    joint: bpy.props.StringProperty(name="SMPL Joint")
    bone: bpy.props.StringProperty(name="Bone", description="The rig's bone that plays this SMPL joint")


def register():
    bpy.utils.register_class(TRAM_PG_bone_map_item)
    bpy.types.Object.tram_bone_map = bpy.props.CollectionProperty(type=TRAM_PG_bone_map_item)
    bpy.types.Object.tram_bone_map_index = bpy.props.IntProperty()
    bpy.types.Object.tram_bone_map_preset = bpy.props.StringProperty(name="Bone Map Preset")


def unregister():
    for name in ("tram_bone_map", "tram_bone_map_index", "tram_bone_map_preset"):
        delattr(bpy.types.Object, name)
    bpy.utils.unregister_class(TRAM_PG_bone_map_item)


# --- bone maps on objects (saved with the .blend) ---------------------------------------------

def store_map(obj, mapping: dict, preset: str = "") -> None:
    obj.tram_bone_map.clear()
    for joint in maps.JOINTS:
        item = obj.tram_bone_map.add()
        item.joint = joint
        item.bone = mapping.get(joint, "")
    obj.tram_bone_map_preset = preset


def stored_map(obj) -> dict:
    return {item.joint: item.bone for item in obj.tram_bone_map if item.bone}


def detect_map(obj) -> tuple[dict, str]:
    preset, _ = maps.detect(b.name for b in obj.data.bones)
    if not preset:
        raise maps.BoneMapError(f"{obj.name}: no bone-map preset matches its bone names; "
                                "fill the bone map by hand or load one from JSON")
    return maps.resolve(preset, [b.name for b in obj.data.bones]), preset


def bone_map(obj) -> dict:
    """The object's stored map, else the detected preset's (stored for next time)."""
    mapping = stored_map(obj)
    if not mapping:
        mapping, preset = detect_map(obj)
        store_map(obj, mapping, preset)
    return maps.check_map(mapping, [b.name for b in obj.data.bones], where=f"{obj.name}'s bone map")


# --- reading rigs and poses ---------------------------------------------------------------------

def rig_of(obj) -> solve.Rig:
    bones = obj.data.bones
    names = [b.name for b in bones]
    index = {n: i for i, n in enumerate(names)}
    parents = [index[b.parent.name] if b.parent else -1 for b in bones]
    rest = np.empty(16 * len(bones), dtype=np.float32)
    bones.foreach_get("matrix_local", rest)
    rest = np.swapaxes(rest.reshape(-1, 4, 4), 1, 2).astype(np.float64)   # foreach_get is column-major
    return solve.Rig(names, parents, rest, np.array(obj.matrix_world, dtype=np.float64))


def action_frames(obj) -> np.ndarray:
    anim = obj.animation_data
    if anim is None or anim.action is None:
        raise ValueError(f"{obj.name}: no action to read the motion from")
    start, end = anim.action.frame_range
    return np.arange(int(round(start)), int(round(end)) + 1)


def sample_pose(context, obj, frames) -> np.ndarray:
    """World matrices (F,n,4,4) of every pose bone of obj at each frame (evaluated by Blender)."""
    scene = context.scene
    keep = scene.frame_current
    n = len(obj.pose.bones)
    out = np.empty((len(frames), n, 4, 4))
    buf = np.empty(16 * n, dtype=np.float32)
    try:
        for i, frame in enumerate(frames):
            scene.frame_set(int(frame))
            obj.pose.bones.foreach_get("matrix", buf)
            out[i] = np.array(obj.matrix_world) @ np.swapaxes(buf.reshape(n, 4, 4), 1, 2)
    finally:
        scene.frame_set(keep)
    return out


def write_pose_action(obj, name: str, frames, L: np.ndarray, rotate: list, locate: list):
    """A new action on obj keying rotation_quaternion of bones `rotate` and location of `locate`
    from local matrices L (F,n,4,4); every other pose channel of the rig is reset to rest."""
    quats, locs = solve.channels_from_local(L)
    previous = obj.animation_data.action if obj.animation_data else None
    if previous is not None:
        previous.use_fake_user = True     # unassigned below: keep it through saving
    writer = ActionWriter(obj, name)
    names = [b.name for b in obj.pose.bones]
    for pb in obj.pose.bones:
        pb.rotation_mode = "QUATERNION"
        pb.location = (0.0, 0.0, 0.0)
        pb.rotation_quaternion = (1.0, 0.0, 0.0, 0.0)
        pb.scale = (1.0, 1.0, 1.0)
    for b in rotate:
        writer.write(f'pose.bones["{names[b]}"].rotation_quaternion', frames, quats[:, b], group=names[b])
    for b in locate:
        writer.write(f'pose.bones["{names[b]}"].location', frames, locs[:, b], group=names[b])
    return writer.action


def constrained_bones(obj, mapping: dict) -> list[str]:
    """Mapped bones with active constraints: those override baked keys (e.g. a generated Rigify
    rig's DEF- bones follow its controls)."""
    return [b for b in mapping.values() if any(not c.mute and c.influence > 0 for c in obj.pose.bones[b].constraints)]


def take_of(obj) -> str:
    return obj.get(TAKE_PROP) or obj.name


def retarget(context, source, target, in_place: bool = False, frames=None, name: str = ""):
    """Bake source's motion onto target as a new action (assigned to target); source untouched.
    Returns (action, leg-length scale)."""
    if source == target:
        raise ValueError(f"{source.name}: source and target are the same armature")
    src_map, tgt_map = bone_map(source), bone_map(target)
    frames = action_frames(source) if frames is None else np.asarray(frames)
    src, tgt = rig_of(source), rig_of(target)
    pose = sample_pose(context, source, frames)
    world_rot, root, scale = solve.retarget_world(src, src_map, pose, tgt, tgt_map, in_place=in_place)
    L = solve.pose_channels(tgt, world_rot, root, len(frames))
    action = write_pose_action(target, name or f"{take_of(source)}_{target.name}", frames, L,
                               sorted(world_rot), [root[0]])
    action["tram_retarget_source"] = source.name
    return action, scale
