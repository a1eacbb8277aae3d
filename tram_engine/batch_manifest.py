"""The clips of a `tram batch` and its manifest (tram_engine.batch runs them).

Inputs are videos, frame folders, folders of either and list files, expanded to named clips.
The manifest, OUT/tram-batch.json, records each clip's state; it is always written whole (a temp
file renamed over it), so a crash or a kill leaves the last state written.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from .bench_real import IMAGE_SUFFIXES, VIDEO_SUFFIXES, find_clips

MANIFEST_NAME = "tram-batch.json"
MANIFEST_FORMAT = "tram-batch-manifest"
MANIFEST_VERSION = 1
STATES = ("pending", "running", "done", "failed")


# ---------------------------------------------------------------- inputs

@dataclass(frozen=True)
class Clip:
    name: str
    input: Path


def _has_images(folder: Path) -> bool:
    return any(p.suffix.lower() in IMAGE_SUFFIXES for p in folder.iterdir())


def _expand_path(path: Path, where: str, allow_list: bool) -> list[Path]:
    if path.is_dir():
        clips = find_clips(path)
        if clips:
            return [c.resolve() for c in clips]
        if _has_images(path):                  # a frame folder given itself
            return [path.resolve()]
        raise ValueError(f"{where}: no videos ({', '.join(VIDEO_SUFFIXES)}) or frame folders in it")
    if path.is_file():
        if path.suffix.lower() in VIDEO_SUFFIXES:
            return [path.resolve()]
        if not allow_list:
            raise ValueError(f"{where}: not a video or a folder (a list file cannot name another list file)")
        return _read_list(path)
    raise ValueError(f"{where}: no such file or folder")


def _read_list(path: Path) -> list[Path]:
    """One clip path a line; blank lines and '#' comments skipped; relative paths from the list's folder."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not a readable list of clips ({exc})") from exc
    paths = []
    for number, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        entry = Path(line).expanduser()
        if not entry.is_absolute():
            entry = path.parent / entry
        paths += _expand_path(entry, f"{path}:{number}: {line}", allow_list=False)
    if not paths:
        raise ValueError(f"{path}: the list names no clips")
    return paths


def expand_inputs(inputs, known: dict[str, str] | None = None) -> list[Clip]:
    """Videos, folders of clips and list files -> clips in the given order, each path once.
    known: input path -> name from an earlier run's manifest (names stay the same across runs)."""
    known = dict(known or {})
    if not inputs:
        raise ValueError("tram batch needs at least one input (a video, a folder of clips or a list file)")
    paths: list[Path] = []
    seen = set()
    for item in inputs:
        for path in _expand_path(Path(item).expanduser(), str(item), allow_list=True):
            if str(path) not in seen:
                seen.add(str(path))
                paths.append(path)
    names = {str(p): known[str(p)] for p in paths if str(p) in known}
    taken = set(known.values())
    new = [p for p in paths if str(p) not in names]
    stems = Counter(p.stem for p in new)
    by_parent = Counter(f"{p.stem}-{p.parent.name}" for p in new)
    for p in new:
        candidates = [p.stem] if stems[p.stem] == 1 else []
        if by_parent[f"{p.stem}-{p.parent.name}"] == 1:
            candidates.append(f"{p.stem}-{p.parent.name}")
        candidates.append(f"{p.stem}-{hashlib.sha1(str(p).encode()).hexdigest()[:8]}")
        name = next((c for c in candidates if c not in taken), None)
        if name is None:
            raise ValueError(f"{p}: cannot give it a clip name that no other clip has ({', '.join(candidates)})")
        names[str(p)] = name
        taken.add(name)
    return [Clip(names[str(p)], p) for p in paths]


# ---------------------------------------------------------------- manifest

def _write_atomic(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".partial", dir=path.parent)
    try:
        os.fchmod(fd, 0o644)            # mkstemp's 0600 would hide the manifest from the other users of OUT
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


class Manifest:
    """OUT/tram-batch.json: {"format", "version", "options", "clips": {name: entry}}."""

    def __init__(self, path: Path, data: dict):
        self.path = path
        self.data = data

    @property
    def clips(self) -> dict:
        return self.data["clips"]

    @classmethod
    def load(cls, out_dir: Path) -> Manifest:
        path = Path(out_dir) / MANIFEST_NAME
        if not path.exists():
            return cls(path, {"format": MANIFEST_FORMAT, "version": MANIFEST_VERSION, "options": None, "clips": {}})
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ValueError(f"{path}: not a readable tram batch manifest ({exc})") from exc
        if not isinstance(data, dict) or data.get("format") != MANIFEST_FORMAT:
            raise ValueError(f"{path}: not a tram batch manifest (field 'format' is not {MANIFEST_FORMAT!r})")
        if not isinstance(data.get("version"), int) or data["version"] > MANIFEST_VERSION:
            raise ValueError(f"{path}: manifest version {data.get('version')!r} is not one this engine reads")
        if not isinstance(data.get("clips"), dict):
            raise ValueError(f"{path}: field 'clips' is not an object")
        for name, entry in data["clips"].items():
            if not isinstance(entry, dict) or entry.get("state") not in STATES or not entry.get("input"):
                raise ValueError(f"{path}: clip {name!r} has no valid 'state' ({', '.join(STATES)}) and 'input'")
        return cls(path, data)

    def save(self) -> None:
        self.data["updated"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        _write_atomic(self.path, json.dumps(self.data, indent=1, default=str) + "\n")

    def update(self, name: str, **fields) -> None:
        self.clips[name].update(fields)
        self.save()


def new_entry(clip: Clip) -> dict:
    return {"input": str(clip.input), "state": "pending", "error": "", "attempts": 0}
