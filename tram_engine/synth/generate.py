"""`tram synth`: render a ground-truth benchmark scene with Blender, cached by a settings hash.

The render runs in a child process (benchmarks/synth/render_scene.py on the PyPI bpy module or a
Blender binary), so a renderer crash cannot take the caller down. A scene is rendered into a
temporary folder next to the cache and renamed into `<cache>/<hash>` only once it is complete,
so the cache never holds half a scene. The hash covers the canonical settings JSON and the
renderer version (a constant plus a digest of the scene code).

Scene folder: video.mp4 (H.264), masks/000000.png... (8-bit, 0 = background, person k of P has
value round(255 k / P)), gt.npz, settings.json, render_info.json (timings), render.log, textures/.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .motion import motion_file
from .settings import (
    DEFAULT_FRAMES,
    PRESETS,
    SynthSettings,
    default_cache_dir,
    render_script_path,
    settings_hash,
)

REQUIRED_FILES = ("video.mp4", "gt.npz", "settings.json", "render_info.json")
STDERR_TAIL_LINES = 25


class SynthError(RuntimeError):
    """The render child failed, hung or could not start; the message carries its output tail."""


# The render has hung when its folder and log stay unchanged this long. A slow render (a loaded
# machine) keeps writing frames, so no limit on the total time: that made renders fail under load.
STALL_SECONDS = 900.0


def _activity(folder: Path) -> frozenset:
    """Every file under folder with its size and modification time: changes while the render works."""
    seen = []
    for root, _, files in os.walk(folder):
        for name in files:
            try:
                st = os.stat(os.path.join(root, name))
            except OSError:       # renamed or removed while we looked
                continue
            seen.append((os.path.join(root, name), st.st_size, st.st_mtime_ns))
    return frozenset(seen)


def _run_until_done_or_stalled(command: list[str], stdout, stderr, watched: Path, stall: float) -> int:
    """Exit code of the child; raises SynthError when it writes nothing under `watched` for `stall` s."""
    child = subprocess.Popen(command, stdout=stdout, stderr=stderr, stdin=subprocess.DEVNULL)
    try:
        last, changed = _activity(watched), time.monotonic()
        while True:
            try:
                return child.wait(timeout=min(1.0, stall / 4))
            except subprocess.TimeoutExpired:
                pass
            now_seen = _activity(watched)
            if now_seen != last:
                last, changed = now_seen, time.monotonic()
            elif time.monotonic() - changed > stall:
                raise SynthError(f"synth render hung: no output for {stall:.0f} s (stopped it)")
    finally:
        if child.poll() is None:      # hung, or the caller was interrupted: leave no renderer behind
            child.kill()
            child.wait()


def is_complete(folder: Path) -> bool:
    return all((folder / name).is_file() for name in REQUIRED_FILES) and (folder / "masks").is_dir()


def _render_command(python: str, job: Path, out: Path) -> list[str]:
    script = render_script_path()
    if not script.is_file():
        raise SynthError(f"the render script {script} is missing (it ships in the repository, not the package)")
    if Path(python).name.lower().startswith("blender"):
        return [python, "-b", "--factory-startup", "--python-exit-code", "1", "--python", str(script), "--",
                "--settings", str(job), "--out", str(out)]
    return [python, str(script), "--settings", str(job), "--out", str(out)]


def _tail(path: Path, lines: int) -> str:
    try:
        text = path.read_text(errors="replace").splitlines()
    except OSError:
        return ""
    return "\n".join(text[-lines:])


def _export(scene: Path, out_dir: Path) -> Path:
    """Hard-link (or copy) the scene's files into out_dir."""
    out_dir.mkdir(parents=True, exist_ok=True)
    for src in scene.rglob("*"):
        dst = out_dir / src.relative_to(scene)
        if src.is_dir():
            dst.mkdir(exist_ok=True)
            continue
        if dst.exists():
            dst.unlink()
        try:
            os.link(src, dst)
        except OSError:
            shutil.copy2(src, dst)
    return out_dir


def synthesize(settings: SynthSettings, out_dir: str | Path | None = None, cache_dir: str | Path | None = None,
               python: str | None = None, stall_seconds: float = STALL_SECONDS, log=None) -> Path:
    """Render the scene of `settings` (or reuse the cached one); returns the scene folder, or
    out_dir when given (the scene is linked or copied there). A render that writes nothing for
    stall_seconds is stopped and reported as hung."""
    log = log or (lambda message: None)
    cache = Path(cache_dir) if cache_dir else default_cache_dir()
    key = settings_hash(settings)
    scene = cache / key[:24]
    if is_complete(scene):
        log(f"synth: cached scene {scene}")
    else:
        motion_path = motion_file(settings.motion)
        if scene.exists():   # a folder someone emptied by hand; ours only ever appear complete
            shutil.rmtree(scene)
        cache.mkdir(parents=True, exist_ok=True)
        python = python or os.environ.get("TRAM_BLENDER_PYTHON") or sys.executable
        work = Path(tempfile.mkdtemp(prefix=f".tmp-{key[:12]}-", dir=cache))
        try:
            job = work / "job.json"
            job.write_text(json.dumps({"settings": settings.to_dict(), "motion_path": str(motion_path)}))
            out = work / "scene"
            log_path = work / "render.log"
            err_path = work / "render.err"
            start = time.perf_counter()
            log(f"synth: rendering {settings.frames} frames at {settings.width}x{settings.height} "
                f"({settings.preset}, seed {settings.seed}) ...")
            with open(log_path, "wb") as stdout, open(err_path, "wb") as stderr:
                try:
                    rc = _run_until_done_or_stalled(_render_command(python, job, out), stdout, stderr, work,
                                                    stall_seconds)
                except SynthError as exc:
                    raise SynthError(f"{exc}; last output:\n" + _tail(log_path, STDERR_TAIL_LINES)) from None
                except OSError as exc:
                    raise SynthError(f"synth render could not start {python!r}: {exc}") from None
            if rc != 0 or not is_complete(out):
                raise SynthError(f"synth render failed (exit code {rc}, {python}); stderr tail:\n"
                                 + (_tail(err_path, STDERR_TAIL_LINES) or _tail(log_path, STDERR_TAIL_LINES)))
            shutil.copy2(log_path, out / "render.log")
            try:
                os.rename(out, scene)
            except OSError:
                if not is_complete(scene):   # another process won the race with a complete scene
                    raise
            log(f"synth: rendered in {time.perf_counter() - start:.1f} s -> {scene}")
        finally:
            shutil.rmtree(work, ignore_errors=True)
    return _export(scene, Path(out_dir)) if out_dir else scene


@dataclass
class GroundTruth:
    """gt.npz of a scene. P people, F frames, K keyframes; world +Z up, metres, floor z = 0;
    cameras camera-to-world with OpenCV axes (x right, y down, z forward)."""

    path: Path
    settings: dict
    K: np.ndarray              # (3,3) fx = fy, principal point (W/2, H/2)
    cam_R: np.ndarray          # (F,3,3)
    cam_T: np.ndarray          # (F,3) camera centres
    fps: float
    joints_world: np.ndarray   # (P,F,24,3) = forward_kinematics(rest_joints, rotations, transl)
    root_world: np.ndarray     # (P,F,3) joint 0
    transl: np.ndarray         # (P,F,3)
    rotations: np.ndarray      # (P,F,24,3,3) 0 = global orientation (canonical -> world), 1..23 parent-relative
    rest_joints: np.ndarray    # (P,24,3) SMPL canonical (Y up), pelvis at the origin
    heights: np.ndarray        # (P,) stature in metres
    contacts: np.ndarray       # (P,F,2) bool: left, right foot on the ground
    masks: np.ndarray          # (F,H,W) uint8: 0 background, k = person k (1-based), occlusions applied
    keyframes: np.ndarray      # (K,) frame indices with depth
    depth: np.ndarray          # (K,H,W) float32 planar depth (camera z) in metres, 0 = no surface
    boxes: np.ndarray          # (N,7) walls and props: centre xyz, size xyz, yaw about +Z
    box_is_wall: np.ndarray    # (N,) bool
    floor: np.ndarray          # (4,) x0, y0, x1, y1 of the floor rectangle

    @property
    def num_frames(self) -> int:
        return len(self.cam_R)

    @property
    def image_size(self) -> tuple[int, int]:
        return int(self.masks.shape[2]), int(self.masks.shape[1])

    @property
    def intrinsics(self) -> list[float]:
        """[fx, fy, cx, cy], as the camera backends take them."""
        return [float(self.K[0, 0]), float(self.K[1, 1]), float(self.K[0, 2]), float(self.K[1, 2])]

    def depth_by_frame(self) -> dict[int, np.ndarray]:
        """The keyframes' depth maps by frame index, as the depth scale takes them."""
        return {int(k): d for k, d in zip(self.keyframes, self.depth)}

    @property
    def video(self) -> Path:
        return self.path / "video.mp4"

    @property
    def mask_dir(self) -> Path:
        return self.path / "masks"

    def project(self, points_world: np.ndarray, frame: int) -> np.ndarray:
        """Pixels (N,2) of world points (N,3) in one frame (OpenCV pixel centres at integers)."""
        Xc = (np.asarray(points_world, dtype=np.float64) - self.cam_T[frame]) @ self.cam_R[frame]
        uvw = Xc @ self.K.T
        return uvw[:, :2] / uvw[:, 2:3]


def load_ground_truth(folder: str | Path) -> GroundTruth:
    folder = Path(folder)
    path = folder / "gt.npz"
    if not path.is_file():
        raise FileNotFoundError(f"{folder}: no gt.npz (not a synth scene folder)")
    with np.load(path) as data:
        d = {k: data[k] for k in data.files}
    names = ("K", "cam_R", "cam_T", "joints_world", "root_world", "transl", "rotations", "rest_joints",
             "heights", "contacts", "masks", "keyframes", "depth", "boxes", "box_is_wall", "floor")
    return GroundTruth(folder, json.loads(str(d["settings_json"])), fps=float(d["fps"]),
                       **{name: d[name] for name in names})


# ---------------------------------------------------------------------------------------------
# command line


def _parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--size must look like 640x360, got {text!r}") from None
    return w, h


def _cmd_synth(args) -> int:
    width, height = _parse_size(args.size)
    settings = SynthSettings(seed=args.seed, frames=args.frames, width=width, height=height, fps=args.fps,
                             preset=args.preset, focal=args.focal, num_people=args.people,
                             keyframe_every=args.keyframe_every, motion=args.motion)
    try:
        folder = synthesize(settings, out_dir=args.out, cache_dir=args.cache, python=args.python,
                            log=lambda m: print(m, file=sys.stderr))
    except SynthError as exc:
        print(f"tram synth: error: {exc}", file=sys.stderr)
        return 1
    print(folder)
    return 0


def add_cli(subparsers) -> None:
    """Register `synth` on an argparse subparsers object (tram_engine.cli wires it in)."""
    p = subparsers.add_parser("synth", help="render a synthetic ground-truth benchmark scene with Blender")
    p.add_argument("--out", required=True, help="folder to put the scene in (files are linked from the cache)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--frames", type=int, help="frame count (default: 240, 900 for the long preset)")
    p.add_argument("--size", default="640x360", help="WIDTHxHEIGHT (even numbers)")
    p.add_argument("--fps", type=float, default=30.0)
    p.add_argument("--preset", default="walk-along", choices=PRESETS,
                   help="camera motion: " + ", ".join(f"{k} ({v} frames)" for k, v in DEFAULT_FRAMES.items()))
    p.add_argument("--focal", type=float, help="focal length in pixels (default 0.9 x width)")
    p.add_argument("--people", type=int, default=1, help="number of people")
    p.add_argument("--motion", default="amass-hbp",
                   help="what the people do: amass-hbp (AMASS's sample: stepping, kicking and turning; needs "
                        "the shared data), procedural-walk (a plain walk, needs nothing), or an AMASS .npz")
    p.add_argument("--keyframe-every", type=int, default=10, help="depth map every N frames")
    p.add_argument("--cache", help="cache folder (default $TRAM_SYNTH_CACHE or <repo>/.cache/synth)")
    p.add_argument("--python", help="Python with bpy, or a Blender binary (default $TRAM_BLENDER_PYTHON "
                                    "or this Python)")
    p.set_defaults(func=_cmd_synth)

