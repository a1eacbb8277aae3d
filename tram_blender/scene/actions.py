"""One helper over Blender's two action APIs.

Blender 4.4+ (and only that in 5.0): slotted actions, action -> slot -> layer -> strip -> channelbag
-> fcurves. Blender 4.2/4.3: legacy Action.fcurves. Features are detected, not version numbers.
Keys are written in bulk (keyframe_points.add + foreach_set), LINEAR, hundreds of times faster
than keyframe_insert.
"""

from __future__ import annotations

import bpy
import numpy as np

LINEAR = 1  # the interpolation enum as an int for foreach_set


class ActionWriter:
    """Creates an action for one datablock (an object, or a camera's data for its lens) and writes
    whole fcurves from arrays."""

    def __init__(self, owner: bpy.types.ID, name: str):
        self.action = bpy.data.actions.new(name)
        self.action.use_fake_user = True  # takes survive saving even if unassigned later
        anim = owner.animation_data_create()
        if _is_slotted(self.action):
            self.slot = self.action.slots.new(id_type=owner.id_type, name=owner.name)
            strip = self.action.layers.new("Layer").strips.new(type="KEYFRAME")
            bag = strip.channelbag(self.slot, ensure=True)
            anim.action = self.action
            anim.action_slot = self.slot
            self._new = lambda path, index, group: _channelbag_fcurve(bag, path, index, group)
        else:
            self.slot = None
            anim.action = self.action
            self._new = lambda path, index, group: self.action.fcurves.new(path, index=index, action_group=group)

    def write(self, data_path: str, frames: np.ndarray, values: np.ndarray, group: str = "") -> None:
        """values (N,) or (N,C): one fcurve per column, index = column."""
        values = np.asarray(values, dtype=np.float64)
        if values.ndim == 1:
            values = values[:, None]
        frames = np.asarray(frames, dtype=np.float64)
        n = len(frames)
        co = np.empty(2 * n, dtype=np.float64)
        co[0::2] = frames
        interp = np.full(n, LINEAR, dtype=np.int32)
        for index in range(values.shape[1]):
            fcurve = self._new(data_path, index, group)
            fcurve.keyframe_points.add(n)
            co[1::2] = values[:, index]
            fcurve.keyframe_points.foreach_set("co", co.astype(np.float32))
            fcurve.keyframe_points.foreach_set("interpolation", interp)
            fcurve.update()


def _channelbag_fcurve(bag, data_path: str, index: int, group: str):
    # 4.4/4.5's fcurves.new() has no group_name (5.0 added it): the group is set on the new curve.
    fcurve = bag.fcurves.new(data_path, index=index)
    if group:
        fcurve.group = bag.groups.get(group) or bag.groups.new(group)
    return fcurve


def _is_slotted(action) -> bool:
    return hasattr(action, "slots") and hasattr(action, "layers")


def object_fcurves(obj: bpy.types.ID):
    """The fcurves animating obj (an object or other datablock) through its assigned action (either API)."""
    anim = obj.animation_data
    if anim is None or anim.action is None:
        return []
    action = anim.action
    if _is_slotted(action):
        from bpy_extras import anim_utils

        bag = anim_utils.action_get_channelbag_for_slot(action, anim.action_slot)
        return list(bag.fcurves) if bag else []
    return list(action.fcurves)
