"""Panels (3D Viewport, Sequencer, Clip Editor) and add-on preferences."""

from . import panels, prefs


def register():
    prefs.register()
    panels.register()


def unregister():
    panels.unregister()
    prefs.unregister()
