"""Retarget bake speed: ours (sample once, solve in numpy, bulk keys) vs the per-frame baseline
(set each target bone's matrix in hierarchy order, update, keyframe_insert), same run, same rig.

  .venv/bin/python benchmarks/bench_retarget.py [--frames 300]
Prints a table with the ratio and the largest joint difference between the two results.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import bpy  # noqa: E402
from mathutils import Matrix  # noqa: E402

from helpers.rigs import MIXAMO_NAMES, a_pose_joints, build_rig  # noqa: E402
from helpers.synthetic import random_result  # noqa: E402
from tram_blender.retarget import bake, solve  # noqa: E402
from tram_blender.scene.build import BuildOptions, build_take  # noqa: E402


def setup(frames: int, seed: int = 0):
    bpy.ops.wm.read_homefile(use_empty=True)
    rng = np.random.default_rng(seed)
    result = random_result(rng, num_frames=frames, num_people=1)
    result.source.fps = 30.0
    source = build_take(bpy.context, result, BuildOptions(background_video=False)).armatures[0]
    target = build_rig("Character", MIXAMO_NAMES, a_pose_joints(), rng)
    return source, target, bake.action_frames(source)


def heads(obj, frames):
    out = []
    for f in frames:
        bpy.context.scene.frame_set(int(f))
        out.append([np.array(obj.matrix_world @ pb.head) for pb in obj.pose.bones])
    return np.array(out)


def time_ours(source, target, frames) -> float:
    t0 = time.perf_counter()
    bake.retarget(bpy.context, source, target, frames=frames)
    return time.perf_counter() - t0


def time_baseline(source, target, frames) -> float:
    """Same world rotations and root (from our solver, untimed), applied the usual add-on way."""
    src_map, tgt_map = bake.bone_map(source), bake.bone_map(target)
    pose = bake.sample_pose(bpy.context, source, frames)
    tgt = bake.rig_of(target)
    world_rot, root, _ = solve.retarget_world(bake.rig_of(source), src_map, pose, tgt, tgt_map)
    W = np.array(target.matrix_world)
    W_inv, W_rot = np.linalg.inv(W), solve.rotation_part(W)
    order = [b for b in tgt.order() if b in world_rot]
    target.animation_data_clear()
    for pb in target.pose.bones:
        pb.rotation_mode = "QUATERNION"
    t0 = time.perf_counter()
    for i, frame in enumerate(frames):
        bpy.context.scene.frame_set(int(frame))
        for b in order:
            pb = target.pose.bones[tgt.names[b]]
            M = np.array(pb.matrix)
            M[:3, :3] = W_rot.T @ world_rot[b][i]
            if b == root[0]:
                M[:3, 3] = (W_inv @ np.r_[root[1][i], 1.0])[:3]
            pb.matrix = Matrix(M.tolist())
            bpy.context.view_layer.update()   # children read their parent's new matrix
            pb.keyframe_insert("rotation_quaternion", frame=int(frame))
            if b == root[0]:
                pb.keyframe_insert("location", frame=int(frame))
    return time.perf_counter() - t0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=300)
    args = p.parse_args(argv)
    import tram_blender

    tram_blender.register()
    source, target, frames = setup(args.frames)
    ours = time_ours(source, target, frames)
    ours_heads = heads(target, frames)
    source, target, frames = setup(args.frames)
    base = time_baseline(source, target, frames)
    diff = np.abs(heads(target, frames) - ours_heads).max()
    print(f"retarget bake, {args.frames} frames, SMPL take -> 27-bone Mixamo rig")
    print(f"{'method':<44}{'seconds':>10}{'ratio':>10}")
    print(f"{'baseline: per-bone matrix + keyframe_insert':<44}{base:>10.3f}{1.0:>10.2f}")
    print(f"{'ours: sample once, numpy solve, bulk keys':<44}{ours:>10.3f}{base / ours:>10.2f}")
    print(f"largest joint difference between the two: {1000 * diff:.4f} mm")
    return 0


if __name__ == "__main__":
    sys.exit(main())
