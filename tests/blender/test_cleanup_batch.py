"""The batch tool's motion options: clean-up, retargeting onto a rig file, engine exports."""

import numpy as np

import bpy
from helpers.rigs import MIXAMO_NAMES, a_pose_joints, build_rig
from helpers.synthetic import random_result
from tram_blender import batch
from tram_engine.contract import save_result


def test_batch_cleans_retargets_and_exports(clean_scene, rng, tmp_path):
    build_rig("Character", MIXAMO_NAMES, a_pose_joints(), rng)
    rig = tmp_path / "character.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(rig))
    result = random_result(rng, num_frames=12, num_people=2)
    result.source.fps = 30.0
    npz = save_result(result, tmp_path / "take.npz")
    out = tmp_path / "out"
    code = batch.main([str(npz), "--out", str(out / "{take}.blend"), "--foot-lock", "--filter", "0.3",
                       "--retarget", str(rig), "--unreal", str(out / "{take}_ue.fbx"),
                       "--gltf", str(out / "{take}.glb")])
    assert code == 0
    assert {"take.blend", "take_ue.fbx", "take.glb"} <= {p.name for p in out.iterdir()}
    bpy.ops.wm.open_mainfile(filepath=str(out / "take.blend"))
    characters = [o for o in bpy.data.objects if o.type == "ARMATURE" and o.name.startswith("Character")]
    assert len(characters) == 2                                   # one copy of the rig per person
    actions = {o.animation_data.action.name for o in characters}
    assert actions == {"take_Character", "take_Character.001"}
    takes = [o for o in bpy.data.objects if o.get("tram_take")]
    assert {o.animation_data.action.name for o in takes} == {"take_p0_clean", "take_p1_clean"}
    stored = np.array(list(takes[0]["tram_contacts"])).reshape(-1, 2).astype(bool)
    person = next(p for p in result.people if f"take_{p.name}" == takes[0].name)
    assert np.array_equal(stored, person.contacts)
    assert bpy.data.actions.get("take_p0") is not None           # the uncleaned take is kept


def test_batch_refuses_bad_motion_options(tmp_path, rng, capsys):
    npz = save_result(random_result(rng, num_frames=5, num_people=1), tmp_path / "t.npz")
    assert batch.main([str(npz), "--out", str(tmp_path / "x.blend"), "--filter", "2"]) == 2
    assert batch.main([str(npz), "--out", str(tmp_path / "x.blend"), "--retarget", str(tmp_path / "no.blend")]) == 2
    err = capsys.readouterr().err
    assert "from 0 to 1" in err and "no.blend: rig file not found" in err
