"""Preferences' "Check engine": ask the engine's Python what it has installed."""

from __future__ import annotations

import json
import subprocess

import bpy

from ..jobs import engine_command
from ..settings import get_settings


def check_engine(python: str, models_dir: str = "", timeout: float = 120.0) -> tuple[bool, str]:
    """(ok, report text). Runs `python -m tram_engine doctor --json`."""
    if not python:
        return False, "Engine Python is not set: point it at the Python where tram_engine is installed"
    args = ["doctor", "--json"] + (["--models", models_dir] if models_dir else [])
    try:
        out = subprocess.run(engine_command(python, *args), capture_output=True, text=True, timeout=timeout)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return False, f"cannot run {python}: {exc}"
    if out.returncode != 0:
        tail = (out.stderr or out.stdout).strip().splitlines()
        return False, f"{python} has no working tram_engine: {tail[-1] if tail else 'exit code ' + str(out.returncode)}"
    try:
        report = json.loads(out.stdout)
    except json.JSONDecodeError:
        return False, f"unexpected answer from the engine: {out.stdout[:200]}"
    return True, format_doctor(report)


def format_doctor(report: dict) -> str:
    lines = [f"tram_engine {report.get('engine_version', '?')} on Python {report.get('python', '?')}"]
    for name, info in report.get("packages", {}).items():
        lines.append(f"{name}: {info}")
    for item in report.get("models", []):
        state = "present" if item.get("present") else "MISSING"
        lines.append(f"{item.get('backend')}/{item.get('name')}: {state} ({item.get('path')})")
    for note in report.get("notes", []):
        lines.append(note)
    return "\n".join(lines)


class TRAM_OT_check_engine(bpy.types.Operator):
    """Check the engine's Python: installed packages and model files"""

    bl_idname = "tram.check_engine"
    bl_label = "Check Engine"

    def execute(self, context):
        settings = get_settings(context)
        ok, text = check_engine(settings.engine_python, settings.models_dir)
        context.window_manager.tram_engine_report = text
        for line in text.splitlines():
            print(line)
        self.report({"INFO"} if ok else {"ERROR"}, text.splitlines()[0])
        return {"FINISHED"} if ok else {"CANCELLED"}


def register():
    bpy.types.WindowManager.tram_engine_report = bpy.props.StringProperty(name="Engine report")
    bpy.utils.register_class(TRAM_OT_check_engine)


def unregister():
    bpy.utils.unregister_class(TRAM_OT_check_engine)
    del bpy.types.WindowManager.tram_engine_report
