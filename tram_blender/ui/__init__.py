"""Panels (3D Viewport, Sequencer, Clip Editor) and add-on preferences."""

from . import motion, panels, prefs


def register():
    prefs.register()
    panels.register()
    motion.register()


def unregister():
    motion.unregister()
    panels.unregister()
    prefs.unregister()
