"""Bone-map presets, detection, JSON files and the rest-alignment math (no bpy needed)."""

import json

import numpy as np
import pytest

from helpers.synthetic import random_rotations
from tram_blender.retarget import maps, solve
from tram_engine.skeleton import SMPL_JOINT_NAMES, template_rest_joints

MIXAMO = ["mixamorig:" + n for n in (
    "Hips", "Spine", "Spine1", "Spine2", "Neck", "Head", "HeadTop_End", "LeftUpLeg", "LeftLeg", "LeftFoot",
    "LeftToeBase", "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase", "LeftShoulder", "LeftArm", "LeftForeArm",
    "LeftHand", "LeftHandIndex1", "LeftHandMiddle1", "RightShoulder", "RightArm", "RightForeArm", "RightHand",
    "RightHandMiddle1")]
CMU = ["Hips", "LHipJoint", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase", "RHipJoint", "RightUpLeg", "RightLeg",
       "RightFoot", "RightToeBase", "LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head", "LeftShoulder", "LeftArm",
       "LeftForeArm", "LeftHand", "LeftFingerBase", "RightShoulder", "RightArm", "RightForeArm", "RightHand",
       "RightFingerBase"]
UE4 = ["root", "pelvis", "spine_01", "spine_02", "spine_03", "neck_01", "head"] + [
    f"{b}_{s}" for s in "lr" for b in ("clavicle", "upperarm", "lowerarm", "hand", "middle_01", "thigh", "calf",
                                       "foot", "ball")]
UE5 = UE4 + ["spine_04", "spine_05", "neck_02"]
RIGIFY = ["root", "DEF-spine", "DEF-spine.001", "DEF-spine.002", "DEF-spine.003", "DEF-spine.004", "DEF-spine.005",
          "DEF-spine.006", "DEF-pelvis.L", "DEF-pelvis.R"] + [
    f"DEF-{b}.{s}" for s in "LR" for b in ("thigh", "thigh.L.001", "shin", "foot", "toe", "shoulder", "upper_arm",
                                           "forearm", "hand")] + ["ORG-spine", "thigh_fk.L", "MCH-thigh_parent.L"]
SMPL_FBX = ["m_avg_" + n for n in ("Pelvis", "L_Hip", "R_Hip", "Spine1", "L_Knee", "R_Knee", "Spine2", "L_Ankle",
                                   "R_Ankle", "Spine3", "L_Foot", "R_Foot", "Neck", "L_Collar", "R_Collar", "Head",
                                   "L_Shoulder", "R_Shoulder", "L_Elbow", "R_Elbow", "L_Wrist", "R_Wrist", "L_Hand",
                                   "R_Hand")]

SMPLX = list(SMPL_JOINT_NAMES[:22]) + ["jaw", "left_eye_smplhf", "right_eye_smplhf"] + [
    f"{s}_{f}{i}" for s in ("left", "right") for f in ("index", "middle", "pinky", "ring", "thumb") for i in (1, 2, 3)]


@pytest.mark.parametrize("names, preset, found", [
    (SMPLX, "SMPL", 22),
    (MIXAMO, "Mixamo", 24), (CMU, "CMU BVH", 24), (UE4, "UE4 Mannequin", 24), (UE5, "UE5 Manny", 24),
    (RIGIFY, "Rigify", 22), (SMPL_FBX, "SMPL", 24), (list(SMPL_JOINT_NAMES), "SMPL", 24),
    ([n.replace("mixamorig:", "mixamorig1:") for n in MIXAMO], "Mixamo", 24),
])
def test_detects_each_preset(names, preset, found):
    assert maps.detect(names)[0] == preset
    mapping = maps.resolve(preset, names)
    assert len(mapping) == found and set(mapping.values()) <= set(names)


def test_resolved_names_are_the_rigs_own():
    mapping = maps.resolve("Rigify", RIGIFY)
    assert mapping["left_hip"] == "DEF-thigh.L" and mapping["pelvis"] == "DEF-spine"
    assert maps.resolve("UE5 Manny", UE5)["spine3"] == "spine_05"
    assert maps.resolve("UE4 Mannequin", UE4)["spine3"] == "spine_03"
    assert maps.resolve("SMPL", SMPL_FBX)["left_knee"] == "m_avg_L_Knee"


def test_unknown_rig_is_not_detected():
    assert maps.detect(["Bone", "Bone.001", "pelvis", "head"]) == ("", 0.0)


def test_json_round_trip_and_errors(tmp_path):
    mapping = maps.resolve("Mixamo", MIXAMO)
    path = tmp_path / "m.json"
    maps.save_json(path, mapping, "Mixamo")
    assert maps.load_json(path) == (mapping, "Mixamo")
    path.write_text(json.dumps({"pelvis": "Hips", "left_hip": "LeftUpLeg"}))    # a bare object works too
    assert maps.load_json(path)[0] == {"pelvis": "Hips", "left_hip": "LeftUpLeg"}
    for text, message in [("{not json", "not valid JSON"), ('{"bones": {"elbow": "x", "pelvis": "Hips"}}', "elbow"),
                          ('{"bones": {"left_hip": "LeftUpLeg"}}', "pelvis"),
                          ('{"bones": {"pelvis": "Hips", "spine1": "Hips"}}', "more than one"),
                          ('{"format": "other", "bones": {}}', "not a tram-bone-map")]:
        path.write_text(text)
        with pytest.raises(maps.BoneMapError, match=message) as info:
            maps.load_json(path)
        assert str(path) in str(info.value)
    with pytest.raises(maps.BoneMapError, match="cannot read"):
        maps.load_json(tmp_path / "missing.json")


def test_rest_alignment_turns_target_limbs_onto_the_source(rng):
    src = dict(zip(SMPL_JOINT_NAMES, template_rest_joints(1.7)))
    # Target: bigger, arms in an A-pose and the whole body turned; every limb must come back.
    turn = random_rotations(rng, ())
    tgt = {j: 1.2 * turn @ p for j, p in src.items()}
    for j in ("left_elbow", "left_wrist", "left_hand"):
        tgt[j] = tgt["left_shoulder"] + random_rotations(rng, (), 0.8) @ (tgt[j] - tgt["left_shoulder"])
    D = solve.rest_alignment(src, tgt)
    for joint in SMPL_JOINT_NAMES:
        child = solve.limb_child(joint, SMPL_JOINT_NAMES)
        if child is None:
            continue
        a, b = src[child] - src[joint], D[joint] @ (tgt[child] - tgt[joint])
        np.testing.assert_allclose(b / np.linalg.norm(b), a / np.linalg.norm(a), atol=1e-9)
    # The pelvis frame also matches the hips' left-right line (its twist).
    hips = D["pelvis"] @ (tgt["right_hip"] - tgt["left_hip"])
    np.testing.assert_allclose(hips / np.linalg.norm(hips), (src["right_hip"] - src["left_hip"]) /
                               np.linalg.norm(src["right_hip"] - src["left_hip"]), atol=1e-9)
    assert solve.leg_length(tgt) == pytest.approx(1.2 * solve.leg_length(src))


def test_min_rotation_handles_opposite_directions():
    R = solve.min_rotation(np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -1.0]))
    np.testing.assert_allclose(R @ [0, 0, 1.0], [0, 0, -1.0], atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0)
