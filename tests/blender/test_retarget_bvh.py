"""The CMU BVH (shared data) through Blender's BVH importer, onto the SMPL armature and back."""

from pathlib import Path

import numpy as np
import pytest

import bpy
from helpers.blender_scene import pose_heads_world
from helpers.synthetic import random_result
from tram_blender.retarget import bake, maps
from tram_blender.scene.build import BuildOptions, build_take

CMU = Path(__file__).resolve().parents[3] / "shared" / "data" / "human_motion" / "cmu_bvh_fairmotion" / "01_01.bvh"
FRAMES = 90            # 0.75 s of the 120 Hz capture keeps the test quick
CMU_TO_METRES = 0.056  # the README's scale for these files


def short_copy(src: Path, dst: Path, frames: int) -> Path:
    text = src.read_text().splitlines()
    start = next(i for i, line in enumerate(text) if line.startswith("Frames:"))
    text[start] = f"Frames: {frames}"
    dst.write_text("\n".join(text[:start + 2 + frames]) + "\n")
    return dst


@pytest.mark.skipif(not CMU.is_file(), reason="needs ../shared/data/human_motion (CMU BVH)")
def test_cmu_bvh_to_smpl_and_back(clean_scene, rng, tmp_path):
    bvh = short_copy(CMU, tmp_path / "01_01_short.bvh", FRAMES)
    bpy.ops.import_anim.bvh(filepath=str(bvh), global_scale=CMU_TO_METRES, rotate_mode="QUATERNION",
                            use_fps_scale=False, update_scene_fps=False, frame_start=1)
    cmu = next(o for o in bpy.data.objects if o.type == "ARMATURE")
    original = cmu.animation_data.action
    preset, _ = maps.detect(b.name for b in cmu.data.bones)
    assert preset == "CMU BVH"
    cmu_map = bake.bone_map(cmu)
    names = [cmu_map[j] for j in maps.JOINTS if j in cmu_map]
    frames = np.arange(1, FRAMES + 1)
    before = pose_heads_world(cmu, frames, names)
    assert 0.6 < np.ptp(before[:, :, 2]) < 2.2     # a person-sized body in metres, Z up
    result = random_result(rng, num_frames=5, num_people=1)
    smpl = build_take(bpy.context, result, BuildOptions(background_video=False, set_scene=False)).armatures[0]
    to_smpl, scale = bake.retarget(bpy.context, cmu, smpl, frames=frames)
    back, back_scale = bake.retarget(bpy.context, smpl, cmu, frames=frames)
    assert cmu.animation_data.action == back and back != original
    after = pose_heads_world(cmu, frames, names)
    err = np.linalg.norm(after - before, axis=-1)
    print(f"CMU -> SMPL (scale {scale:.3f}) -> CMU: mean joint error {1000 * err.mean():.2f} mm, "
          f"max {1000 * err.max():.2f} mm over {len(names)} joints x {FRAMES} frames")
    assert back_scale == pytest.approx(1 / scale)
    assert err.mean() < 0.02
