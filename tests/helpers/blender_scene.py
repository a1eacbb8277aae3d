"""Blender-side test helpers (import only where bpy is available)."""

import bpy


def scene_snapshot():
    return {
        "objects": sorted(o.name for o in bpy.data.objects),
        "actions": sorted(a.name for a in bpy.data.actions),
        "collections": sorted(c.name for c in bpy.data.collections),
        "armatures": sorted(a.name for a in bpy.data.armatures),
        "cameras": sorted(c.name for c in bpy.data.cameras),
        "meshes": sorted(m.name for m in bpy.data.meshes),
    }


def pose_heads_world(obj, frames, names):
    """(F,J,3) world positions of the named pose bones' heads at each scene frame."""
    import numpy as np

    out = []
    for f in frames:
        bpy.context.scene.frame_set(int(f))
        mw = np.array(obj.matrix_world)
        out.append([(mw @ np.r_[np.array(obj.pose.bones[n].head), 1.0])[:3] for n in names])
    return np.array(out)


def editor_strips(editor):
    """The sequencer's top-level strips: `strips` from 4.4 on, `sequences` in 4.2/4.3 (gone in 5.0)."""
    return editor.strips if hasattr(editor, "strips") else editor.sequences
