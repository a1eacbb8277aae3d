"""Scene-build speed: bulk keyframing (ours) vs per-key insertion (baseline), same run, same machine.

  .venv/bin/python benchmarks/bench_blender_build.py [--frames 10000] [--people 2]
Prints a table; the goal is a 10,000-frame x 2-person take built in under 3 s.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import bpy  # noqa: E402

from helpers.synthetic import random_result  # noqa: E402
from tram_blender.scene import rig_math  # noqa: E402
from tram_blender.scene.build import BuildOptions, build_take  # noqa: E402
from tram_engine.skeleton import SMPL_JOINT_NAMES  # noqa: E402


def time_ours(result) -> float:
    bpy.ops.wm.read_homefile(use_empty=True)
    t0 = time.perf_counter()
    build_take(bpy.context, result, BuildOptions(background_video=False))
    return time.perf_counter() - t0


def time_baseline(result) -> float:
    """The same keys written one by one with keyframe_points.insert(FAST), after the same rig build."""
    bpy.ops.wm.read_homefile(use_empty=True)
    built = build_take(bpy.context, result, BuildOptions(background_video=False))
    t0 = time.perf_counter()
    for person, arm in zip(result.people, built.armatures):
        action = bpy.data.actions.new("baseline")
        slot = action.slots.new(id_type="OBJECT", name=arm.name)
        bag = action.layers.new("L").strips.new(type="KEYFRAME").channelbag(slot, ensure=True)
        B = np.array([np.array(arm.data.bones[n].matrix_local)[:3, :3] for n in SMPL_JOINT_NAMES])
        J = np.array([np.array(arm.data.bones[n].head_local) for n in SMPL_JOINT_NAMES])
        quats, loc = rig_math.pose_bone_channels(person.rotations, person.joints_world, J, B)
        frames = person.frames + 1
        for j, name in enumerate(SMPL_JOINT_NAMES):
            for k in range(4):
                fc = bag.fcurves.new(f'pose.bones["{name}"].rotation_quaternion', index=k, group_name=name)
                for f, v in zip(frames, quats[:, j, k]):
                    fc.keyframe_points.insert(float(f), float(v), options={"FAST"})
        for k in range(3):
            fc = bag.fcurves.new('pose.bones["pelvis"].location', index=k, group_name="pelvis")
            for f, v in zip(frames, loc[:, k]):
                fc.keyframe_points.insert(float(f), float(v), options={"FAST"})
    return time.perf_counter() - t0


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--frames", type=int, default=10000)
    p.add_argument("--people", type=int, default=2)
    p.add_argument("--baseline-frames", type=int, default=1000, help="baseline size (it is slow)")
    args = p.parse_args()
    rng = np.random.default_rng(0)
    big = random_result(rng, num_frames=args.frames, num_people=args.people, start=0)
    small = random_result(rng, num_frames=args.baseline_frames, num_people=args.people, start=0)
    keys_big = args.people * args.frames * 99 + args.frames * 7
    keys_small = args.people * args.baseline_frames * 99
    ours_small = time_ours(small)
    ours_big = time_ours(big)
    base_small = time_baseline(small)
    rows = [
        ("ours: bulk foreach_set, whole take", args.baseline_frames, ours_small, keys_small),
        ("baseline: keyframe_points.insert, keys only", args.baseline_frames, base_small, keys_small),
        ("ours: bulk foreach_set, whole take", args.frames, ours_big, keys_big),
    ]
    print(f"{'method':<46}{'frames':>8}{'people':>8}{'seconds':>10}{'keys/s':>12}")
    for name, frames, seconds, keys in rows:
        print(f"{name:<46}{frames:>8}{args.people:>8}{seconds:>10.3f}{keys / seconds:>12.0f}")
    print(f"speed-up at {args.baseline_frames} frames (baseline / ours): {base_small / ours_small:.1f}x")
    print(f"goal: {args.frames} frames x {args.people} people under 3 s: "
          f"{'met' if ours_big < 3.0 else 'NOT met'} ({ours_big:.2f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
