"""Where the add-on's settings come from: its preferences when enabled as an add-on, else the
environment (tests, `python -m tram_blender.batch`), else defaults."""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass

ADDON_ID = __package__.rpartition(".")[0] or __package__   # "bl_ext.<repo>.<id>" or "tram_blender"


@dataclass
class Settings:
    engine_python: str = ""
    models_dir: str = ""
    device: str = "auto"
    backend: str = "lite"
    person_height: float = 0.0
    smpl_model: str = ""
    cache_dir: str = ""
    people: str = "all"           # the engine's --people: all, main or a count N
    max_people: int = 8
    lens: tuple = ()              # the engine's lens option and value, e.g. ("--fov", 70.0); () = estimate it
    capture_fps: float = 0.0      # the rate the footage was filmed at (slow motion); 0 = the rate it plays


def get_settings(context=None) -> Settings:
    prefs = None
    if context is not None:
        addon = context.preferences.addons.get(ADDON_ID)
        prefs = addon.preferences if addon else None
    if prefs is not None:
        s = Settings(prefs.engine_python, prefs.models_dir, prefs.device, prefs.backend, prefs.person_height,
                     prefs.smpl_model, prefs.cache_dir)
    else:
        s = Settings()
    env = os.environ
    s.engine_python = s.engine_python or env.get("TRAM_ENGINE_PYTHON", "")
    s.models_dir = s.models_dir or env.get("TRAM_MODELS_DIR", "")
    s.smpl_model = s.smpl_model or env.get("TRAM_SMPL_MODEL", "")
    s.cache_dir = s.cache_dir or env.get("TRAM_CACHE_DIR", "")
    return s


def cache_dir(settings: Settings) -> str:
    if settings.cache_dir:
        return settings.cache_dir
    try:
        import bpy

        return bpy.utils.extension_path_user(ADDON_ID, path="cache", create=True)
    except (ImportError, ValueError, AttributeError, KeyError):
        return os.path.join(tempfile.gettempdir(), "tram_cache")
