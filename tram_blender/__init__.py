"""TRAM for Blender: reconstruct a person and the camera from a video strip, import results.

Registration only; the work lives in scene/ (building), ops/ (operators), ui/ (panels, prefs).
Never imports torch: the engine runs in its own Python as a subprocess.
"""

_modules = []


def register():
    from . import ops, ui

    _modules[:] = [ui, ops]
    for module in _modules:
        module.register()


def unregister():
    for module in reversed(_modules):
        module.unregister()
    _modules.clear()
