"""Headless conversion of many inputs: result files, official TRAM folders or videos -> .blend/FBX/BVH.

  blender -b --python <extension>/tram_blender/batch.py -- INPUT ... --out shot.blend [--fbx f] [--bvh f]
  python -m tram_blender.batch INPUT ... --out shot.blend          (PyPI bpy)

Motion options: --foot-lock, --filter 0..1, --floor-snap, --retarget rig.blend|rig.fbx [--bone-map m.json]
[--in-place], and engine exports --unreal f.fbx, --unity f.fbx, --gltf f.glb (the retargeted rig when given).
With several inputs, output paths take a {take} placeholder (or name a folder ending in /).
Prints one line per input and exits non-zero when any input failed.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import traceback
from pathlib import Path

if __package__ in (None, ""):
    # Run as a script by Blender: make the folder holding tram_blender importable.
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    __package__ = "tram_blender"


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="tram_blender.batch", description=__doc__.split("\n\n")[0])
    p.add_argument("inputs", nargs="+", help="result .npz, TRAM results folder, or video")
    p.add_argument("--out", required=True, help=".blend path ({take} placeholder or folder/ for several inputs)")
    p.add_argument("--fbx", help="FBX path (same placeholder rules)")
    p.add_argument("--bvh", help="BVH path (one file per person)")
    p.add_argument("--fps", type=float, help="frame rate for TRAM folders without --video")
    p.add_argument("--video", help="source video for a TRAM folder")
    p.add_argument("--smpl", help="SMPL model file: exact joints for TRAM folders and a skinned mesh")
    p.add_argument("--engine-python", help="Python with tram_engine, to reconstruct video inputs")
    p.add_argument("--frame-offset", type=int, default=1, help="scene frame of the video's first frame")
    from .retarget.batch_steps import add_arguments

    add_arguments(p)
    return p


def _output_path(template: str | None, take: str, several: bool, suffix: str) -> str | None:
    if not template:
        return None
    if "{take}" in template:
        return template.format(take=take)
    if template.endswith(("/", os.sep)) or os.path.isdir(template):
        return str(Path(template) / f"{take}{suffix}")
    if several:
        raise ValueError(f"{template}: with several inputs, use a {{take}} placeholder or a folder/")
    return template


def _load_input(path: str, args, settings):
    from ._engine import contract, official, smpl_model

    p = Path(path)
    if p.is_dir():
        smpl = smpl_model.load_smpl_model(args.smpl) if args.smpl else None
        fps, size = args.fps, (None, None)
        if args.video:
            import bpy

            clip = bpy.data.movieclips.load(args.video)
            fps = fps or float(clip.fps)
            size = tuple(int(v) for v in clip.size)
            bpy.data.movieclips.remove(clip)
        return official.import_official_folder(p, fps, video=args.video, smpl_model=smpl,
                                               width=size[0], height=size[1])
    if p.suffix.lower() == ".npz":
        return contract.load_result(p)
    if p.is_file():
        return _reconstruct(p, args, settings)
    raise ValueError(f"{path}: no such file or folder")


def _reconstruct(video: Path, args, settings):
    from ._engine import contract
    from .jobs import EngineJob, engine_command
    from .settings import cache_dir

    python = args.engine_python or settings.engine_python
    if not python:
        raise ValueError(f"{video}: reconstructing a video needs --engine-python (or $TRAM_ENGINE_PYTHON)")
    out = Path(cache_dir(settings)) / video.stem / f"{video.stem}.npz"
    job = EngineJob(engine_command(python, "reconstruct", str(video), "-o", str(out), "--progress", "json",
                                   "--backend", settings.backend, "--device", settings.device))
    job.start()
    last = [""]

    def show(state):
        if state.status_text != last[0]:
            last[0] = state.status_text
            print(f"  {state.status_text}", flush=True)

    try:
        code = job.wait(on_update=show)
    except KeyboardInterrupt:
        job.cancel()
        raise
    if code != 0 or job.state.error:
        raise ValueError(f"{video}: {job.state.error or f'engine exited with code {code}'}")
    return contract.load_result(job.state.result or out)


def main(argv: list[str] | None = None) -> int:
    if argv is None:
        argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    args = _parser().parse_args(argv)
    import bpy

    from .retarget import batch_steps
    from .scene.build import BuildOptions, build_take, take_name
    from .scene.export import bvh_paths, export_bvh, export_fbx
    from .settings import get_settings

    settings = get_settings(None)
    several = len(args.inputs) > 1
    try:
        for template, suffix in ((args.out, ".blend"), (args.fbx, ".fbx"), (args.bvh, ".bvh"),
                                 (args.unreal, ".fbx"), (args.unity, ".fbx"), (args.gltf, ".glb")):
            _output_path(template, "take", several, suffix)
        batch_steps.check_arguments(args)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    failures = 0
    for path in args.inputs:
        try:
            bpy.ops.wm.read_homefile(use_empty=True)
            result = _load_input(path, args, settings)
            options = BuildOptions(frame_offset=args.frame_offset, smpl_model_path=args.smpl or settings.smpl_model)
            built = build_take(bpy.context, result, options)
            take = take_name(result, options)
            characters = batch_steps.apply(bpy.context, built, result, args, args.frame_offset)
            written = []
            blend = _output_path(args.out, take, several, ".blend")
            Path(blend).parent.mkdir(parents=True, exist_ok=True)
            bpy.ops.wm.save_as_mainfile(filepath=str(Path(blend).resolve()))
            written.append(blend)
            fbx = _output_path(args.fbx, take, several, ".fbx")
            if fbx:
                written.append(export_fbx(bpy.context, built.armatures, built.camera, fbx))
            bvh = _output_path(args.bvh, take, several, ".bvh")
            if bvh:
                for arm, target in zip(built.armatures, bvh_paths(bvh, built.armatures)):
                    written.append(export_bvh(bpy.context, arm, target))
            written += batch_steps.engine_exports(
                bpy.context, built, characters, args,
                lambda template, suffix: _output_path(template, take, several, suffix))
            print(f"ok    {path} -> {', '.join(written)}", flush=True)
        except KeyboardInterrupt:
            print(f"FAIL  {path}: cancelled", flush=True)
            return 130
        except Exception as exc:  # one bad input must not stop the batch
            failures += 1
            message = str(exc) if isinstance(exc, (ValueError, OSError, RuntimeError)) else repr(exc)
            print(f"FAIL  {path}: {message}", flush=True)
            if os.environ.get("TRAM_DEBUG"):
                traceback.print_exc()
    print(f"{len(args.inputs) - failures} succeeded, {failures} failed", flush=True)
    return 1 if failures else 0


def exit_process(code: int) -> None:
    """Ends the process with the batch's exit code. Imported into Python (not the Blender binary), bpy 4.2
    crashes (SIGSEGV) at interpreter exit after some of Blender's own operators (a glTF export does it), and
    4.2 crashes and 4.5 hangs there while any add-on class is still registered. So in that case the output
    is flushed, Blender's session temp folder removed as its own exit would, and the process ended at once."""
    bpy = sys.modules.get("bpy")
    if bpy is None or bpy.app.binary_path:
        sys.exit(code)
    sys.stdout.flush()
    sys.stderr.flush()
    shutil.rmtree(bpy.app.tempdir, ignore_errors=True)
    os._exit(code)


if __name__ == "__main__":
    exit_process(main())
