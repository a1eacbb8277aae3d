"""The engine's numpy-only modules, found both inside the extension zip and in a source checkout.

Inside the installed extension, tram_engine is a sibling sub-package (bl_ext.<repo>.<id>.tram_engine);
in a checkout, tests and `python -m tram_blender.batch`, it is the top-level tram_engine.
Never imports torch: only contract, geometry, skeleton, conventions, world, the TRAM folder importer,
the SMPL file reader and the plausibility checks.
"""

from __future__ import annotations

import importlib

_parent = __package__.rpartition(".")[0]          # "tram_blender" -> "", "bl_ext.x.id.tram_blender" -> "bl_ext.x.id"
_base = f"{_parent}.tram_engine" if _parent else "tram_engine"

engine = importlib.import_module(_base)
contract = importlib.import_module(f"{_base}.contract")
official = importlib.import_module(f"{_base}.importers.official")
geometry = importlib.import_module(f"{_base}.geometry")
skeleton = importlib.import_module(f"{_base}.skeleton")
conventions = importlib.import_module(f"{_base}.conventions")
smpl_model = importlib.import_module(f"{_base}.body.smpl_model")
progress = importlib.import_module(f"{_base}.progress")
plausibility = importlib.import_module(f"{_base}.metrics.plausibility")
