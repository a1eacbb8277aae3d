# The extension's entry point when this folder is installed as a Blender extension.
from .tram_blender import register, unregister  # noqa: F401
