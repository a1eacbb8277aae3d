"""Synthetic ground-truth benchmark scenes rendered with Blender (`tram synth`); no bpy import here.

The scene is planned in numpy (motion, body, camera_paths, environment, plan) and rendered by
benchmarks/synth/render_scene.py in a child process (generate).
"""

from .generate import GroundTruth, SynthError, add_cli, load_ground_truth, synthesize
from .settings import PRESETS, SynthSettings, renderer_version, settings_hash

__all__ = ["PRESETS", "GroundTruth", "SynthError", "SynthSettings", "add_cli", "load_ground_truth",
           "renderer_version", "settings_hash", "synthesize"]
