"""TRAM engine: video of a person -> metric world-space camera and SMPL motion.

Nothing in this package imports bpy. Modules that the Blender extension reads
(contract, geometry, skeleton, conventions) import only numpy.
"""

__version__ = "0.1.0"
