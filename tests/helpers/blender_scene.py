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
