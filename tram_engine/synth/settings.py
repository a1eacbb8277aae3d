"""Settings of a synthetic benchmark scene and their hash (standard library only)."""

from __future__ import annotations

import hashlib
import os
import json
from dataclasses import asdict, dataclass, fields
from pathlib import Path

# Bump when the scene content or the output layout changes; the source digest below also
# invalidates caches whenever the scene code itself changes.
RENDERER_VERSION = "synth-1"

PRESETS = ("walk-along", "orbit", "pan", "static", "long", "close-follow", "crossing", "leave-return")
# Default length per preset: "long" needs about 30 s for the camera to cover more than 20 m.
DEFAULT_FRAMES = {"walk-along": 240, "orbit": 240, "pan": 240, "static": 240, "long": 900, "close-follow": 240,
                  "crossing": 120, "leave-return": 300}
MOTIONS = ("amass-hbp", "procedural-walk")
DEFAULT_FOCAL_PER_WIDTH = 0.9   # fx = 0.9 W: a 58 deg horizontal field of view
# The modules whose code decides what a scene contains (the cache key includes their digest).
SCENE_MODULES = ("settings.py", "motion.py", "gait.py", "body.py", "camera_paths.py", "environment.py", "plan.py")


@dataclass(frozen=True)
class SynthSettings:
    seed: int = 0
    frames: int | None = None        # None: the preset's default length
    width: int = 640
    height: int = 360
    fps: float = 30.0
    preset: str = "walk-along"
    focal: float | None = None       # pixels, fx = fy; None: 0.9 * width
    num_people: int = 1
    keyframe_every: int = 10         # depth maps on frames 0, k, 2k, ...
    motion: str = "amass-hbp"        # a name in MOTIONS or the path of an AMASS .npz

    def __post_init__(self):
        if self.preset not in PRESETS:
            raise ValueError(f"unknown synth preset {self.preset!r}; choose one of {', '.join(PRESETS)}")
        if self.frames is None:
            object.__setattr__(self, "frames", DEFAULT_FRAMES[self.preset])
        if self.focal is None:
            object.__setattr__(self, "focal", round(DEFAULT_FOCAL_PER_WIDTH * self.width, 6))
        object.__setattr__(self, "fps", float(self.fps))
        object.__setattr__(self, "focal", float(self.focal))
        for name in ("frames", "width", "height", "num_people", "keyframe_every"):
            value = getattr(self, name)
            if int(value) != value or value < 1:
                raise ValueError(f"synth setting {name} must be a positive integer, got {value!r}")
            object.__setattr__(self, name, int(value))
        if self.width < 16 or self.height < 16 or self.width % 2 or self.height % 2:
            raise ValueError(f"synth image size must be even and at least 16x16, got {self.width}x{self.height}")
        if self.fps <= 0 or self.focal <= 0:
            raise ValueError("synth fps and focal must be positive")
        if self.motion not in MOTIONS and not self.motion.endswith(".npz"):
            raise ValueError(f"unknown motion {self.motion!r}; choose one of {', '.join(MOTIONS)} "
                             "or an AMASS .npz path")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> SynthSettings:
        known = {f.name for f in fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown synth settings: {', '.join(sorted(unknown))}")
        return cls(**data)

    def canonical_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))


def source_digest() -> str:
    """sha256 over the code that decides what a scene contains (this package and the bpy script)."""
    here = Path(__file__).resolve().parent
    files = [here / name for name in SCENE_MODULES] + [render_script_path()]
    h = hashlib.sha256()
    for path in files:
        h.update(path.name.encode())
        h.update(path.read_bytes() if path.is_file() else b"missing")
    return h.hexdigest()


def renderer_version() -> str:
    return f"{RENDERER_VERSION}+{source_digest()[:12]}"


def settings_hash(settings: SynthSettings, version: str | None = None) -> str:
    payload = settings.canonical_json() + "\n" + (version or renderer_version())
    return hashlib.sha256(payload.encode()).hexdigest()


def repo_root() -> Path:
    return Path(__file__).resolve().parents[2]


def default_cache_dir() -> Path:
    env = os.environ.get("TRAM_SYNTH_CACHE")
    return Path(env) if env else repo_root() / ".cache" / "synth"


def render_script_path() -> Path:
    return repo_root() / "benchmarks" / "synth" / "render_scene.py"
