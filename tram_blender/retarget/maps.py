"""Bone maps: which bone of a rig plays which SMPL joint (plain Python, no bpy).

A map is {smpl_joint_name: bone_name} over the 24 SMPL joints (missing joints are simply not
driven). Presets list candidate names per joint; a preset is resolved against an armature's
bone names, ignoring case and namespace prefixes ("mixamorig:Hips", "mixamorig1:Hips", "Hips").

Rigify: the preset drives the generated rig's deform bones (DEF-*), which are what game-engine
exports carry, and the metarig's own names when no DEF- bones exist. Control bones are not
mapped: they are constraint-driven, so keys on them are not what the deform bones end up doing.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from .._engine import skeleton

JOINTS = skeleton.SMPL_JOINT_NAMES
PARENTS = skeleton.SMPL_PARENTS


class BoneMapError(ValueError):
    """A bone-map file or mapping that cannot be used; the message names the file and the problem."""


def _sides(template: dict) -> dict:
    """Expand {'{s}_hip': ['{S}UpLeg']} into left/right entries using per-side substitutions."""
    out = {}
    for joint, names in template.items():
        if "{s}" not in joint:
            out[joint] = list(names)
            continue
        for side, subs in (("left", _LEFT), ("right", _RIGHT)):
            out[joint.replace("{s}", side)] = [n.format(**subs) for n in names]
    return out


_LEFT = {"S": "Left", "s": "l", "L": "L", "side": "left"}
_RIGHT = {"S": "Right", "s": "r", "L": "R", "side": "right"}

PRESETS: dict[str, dict[str, list[str]]] = {
    "SMPL": _sides({
        # Our own take armatures and the SMPL-X add-on use SMPL's names; Meshcapade / the SMPL
        # FBX use "Pelvis", "L_Hip", ... (with an m_avg_ / f_avg_ prefix in the FBX).
        "pelvis": ["pelvis"], "spine1": ["spine1"], "spine2": ["spine2"], "spine3": ["spine3"],
        "neck": ["neck"], "head": ["head"],
        "{s}_hip": ["{side}_hip", "{L}_Hip"], "{s}_knee": ["{side}_knee", "{L}_Knee"],
        "{s}_ankle": ["{side}_ankle", "{L}_Ankle"], "{s}_foot": ["{side}_foot", "{L}_Foot"],
        "{s}_collar": ["{side}_collar", "{L}_Collar"], "{s}_shoulder": ["{side}_shoulder", "{L}_Shoulder"],
        "{s}_elbow": ["{side}_elbow", "{L}_Elbow"], "{s}_wrist": ["{side}_wrist", "{L}_Wrist"],
        "{s}_hand": ["{side}_hand", "{L}_Hand"],
    }),
    "Mixamo": _sides({
        "pelvis": ["Hips"], "spine1": ["Spine"], "spine2": ["Spine1"], "spine3": ["Spine2"],
        "neck": ["Neck"], "head": ["Head"],
        "{s}_hip": ["{S}UpLeg"], "{s}_knee": ["{S}Leg"], "{s}_ankle": ["{S}Foot"], "{s}_foot": ["{S}ToeBase"],
        "{s}_collar": ["{S}Shoulder"], "{s}_shoulder": ["{S}Arm"], "{s}_elbow": ["{S}ForeArm"],
        "{s}_wrist": ["{S}Hand"], "{s}_hand": ["{S}HandMiddle1"],
    }),
    "Rigify": _sides({
        "pelvis": ["DEF-spine", "spine"], "spine1": ["DEF-spine.001", "spine.001"],
        "spine2": ["DEF-spine.002", "spine.002"], "spine3": ["DEF-spine.003", "spine.003"],
        "neck": ["DEF-spine.004", "spine.004"], "head": ["DEF-spine.006", "spine.006"],
        "{s}_hip": ["DEF-thigh.{L}", "thigh.{L}"], "{s}_knee": ["DEF-shin.{L}", "shin.{L}"],
        "{s}_ankle": ["DEF-foot.{L}", "foot.{L}"], "{s}_foot": ["DEF-toe.{L}", "toe.{L}"],
        "{s}_collar": ["DEF-shoulder.{L}", "shoulder.{L}"], "{s}_shoulder": ["DEF-upper_arm.{L}", "upper_arm.{L}"],
        "{s}_elbow": ["DEF-forearm.{L}", "forearm.{L}"], "{s}_wrist": ["DEF-hand.{L}", "hand.{L}"],
    }),
    "UE4 Mannequin": _sides({
        "pelvis": ["pelvis"], "spine1": ["spine_01"], "spine2": ["spine_02"], "spine3": ["spine_03"],
        "neck": ["neck_01"], "head": ["head"],
        "{s}_hip": ["thigh_{s}"], "{s}_knee": ["calf_{s}"], "{s}_ankle": ["foot_{s}"], "{s}_foot": ["ball_{s}"],
        "{s}_collar": ["clavicle_{s}"], "{s}_shoulder": ["upperarm_{s}"], "{s}_elbow": ["lowerarm_{s}"],
        "{s}_wrist": ["hand_{s}"], "{s}_hand": ["middle_01_{s}"],
    }),
    # UE5 Manny / Quinn: five spine bones and two neck bones; SMPL's three spine joints take
    # the first, the middle and the last one.
    "UE5 Manny": _sides({
        "pelvis": ["pelvis"], "spine1": ["spine_01"], "spine2": ["spine_03"], "spine3": ["spine_05"],
        "neck": ["neck_01"], "head": ["head"],
        "{s}_hip": ["thigh_{s}"], "{s}_knee": ["calf_{s}"], "{s}_ankle": ["foot_{s}"], "{s}_foot": ["ball_{s}"],
        "{s}_collar": ["clavicle_{s}"], "{s}_shoulder": ["upperarm_{s}"], "{s}_elbow": ["lowerarm_{s}"],
        "{s}_wrist": ["hand_{s}"], "{s}_hand": ["middle_metacarpal_{s}", "middle_01_{s}"],
    }),
    # The CMU database's BVH files (as converted by cgspeed / fairmotion).
    "CMU BVH": _sides({
        "pelvis": ["Hips"], "spine1": ["LowerBack"], "spine2": ["Spine"], "spine3": ["Spine1"],
        "neck": ["Neck"], "head": ["Head"],
        "{s}_hip": ["{S}UpLeg"], "{s}_knee": ["{S}Leg"], "{s}_ankle": ["{S}Foot"], "{s}_foot": ["{S}ToeBase"],
        "{s}_collar": ["{S}Shoulder"], "{s}_shoulder": ["{S}Arm"], "{s}_elbow": ["{S}ForeArm"],
        "{s}_wrist": ["{S}Hand"], "{s}_hand": ["{S}FingerBase"],
    }),
}

# Bones only one preset has: they break ties between look-alike naming schemes
# (Mixamo and CMU share most names; UE4 and UE5 differ in the spine).
_DISTINCTIVE = {
    "Mixamo": ["Spine2", "LeftHandIndex1"],
    "CMU BVH": ["LowerBack", "LHipJoint", "Neck1"],
    "UE4 Mannequin": [],
    "UE5 Manny": ["spine_04", "spine_05", "neck_02"],
    "Rigify": ["DEF-pelvis.L", "pelvis.L", "heel.02.L", "DEF-spine.005"],
    "SMPL": [],
}
MIN_DETECT_FRACTION = 0.6


def normalize(name: str) -> str:
    """Case-insensitive, without a namespace prefix ('mixamorig:Hips' -> 'hips') or an
    SMPL FBX model prefix ('m_avg_L_Hip' -> 'l_hip')."""
    base = name.rsplit(":", 1)[-1].rsplit("|", 1)[-1]
    base = re.sub(r"^(?:[mf]_avg_|smplx?_)", "", base, flags=re.IGNORECASE)
    return base.lower()


def resolve(preset: str, bone_names) -> dict[str, str]:
    """The preset's map onto these bones: {joint: actual bone name} for every joint found."""
    if preset not in PRESETS:
        raise BoneMapError(f"unknown bone-map preset {preset!r}; known: {', '.join(PRESETS)}")
    by_norm: dict[str, str] = {}
    for name in bone_names:
        by_norm.setdefault(normalize(name), name)
    out = {}
    for joint, candidates in PRESETS[preset].items():
        for candidate in candidates:
            hit = by_norm.get(normalize(candidate))
            if hit is not None:
                out[joint] = hit
                break
    return out


def detect(bone_names) -> tuple[str, float]:
    """(preset, score): the preset whose names cover the most SMPL joints on this rig; score is
    the fraction of the preset's joints found plus a small bonus for its distinctive bones.
    ('', 0.0) when no preset covers at least MIN_DETECT_FRACTION of its joints."""
    names = list(bone_names)
    norms = {normalize(n) for n in names}
    best, best_score = "", 0.0
    for preset, joints in PRESETS.items():
        found = len(resolve(preset, names)) / len(joints)
        if found < MIN_DETECT_FRACTION:
            continue
        bonus = 0.01 * sum(normalize(n) in norms for n in _DISTINCTIVE[preset])
        score = found + bonus
        if score > best_score:
            best, best_score = preset, score
    return best, best_score


def check_map(mapping: dict, bone_names=None, where: str = "bone map") -> dict[str, str]:
    """Validate {joint: bone}: known joints, string bones, present on the rig when bone_names given,
    and a root (pelvis) to carry the motion."""
    if not isinstance(mapping, dict):
        raise BoneMapError(f"{where}: expected an object {{smpl_joint: bone_name}}, got {type(mapping).__name__}")
    unknown = [k for k in mapping if k not in JOINTS]
    if unknown:
        raise BoneMapError(f"{where}: unknown SMPL joint(s) {', '.join(map(str, unknown))}; "
                           f"expected names from {', '.join(JOINTS)}")
    bad = [k for k, v in mapping.items() if not isinstance(v, str)]
    if bad:
        raise BoneMapError(f"{where}: bone names must be strings (joint(s) {', '.join(bad)})")
    mapping = {k: v for k, v in mapping.items() if v}
    if bone_names is not None:
        present = set(bone_names)
        missing = sorted(v for v in mapping.values() if v not in present)
        if missing:
            raise BoneMapError(f"{where}: the rig has no bone(s) {', '.join(missing)}")
    if "pelvis" not in mapping:
        raise BoneMapError(f"{where}: no bone for 'pelvis' (the root that carries the motion)")
    doubles = sorted({v for v in mapping.values() if list(mapping.values()).count(v) > 1})
    if doubles:
        raise BoneMapError(f"{where}: bone(s) {', '.join(doubles)} mapped to more than one joint")
    return mapping


def save_json(path, mapping: dict, preset: str = "") -> None:
    data = {"format": "tram-bone-map", "version": 1, "preset": preset,
            "bones": {j: mapping[j] for j in JOINTS if mapping.get(j)}}
    Path(path).write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")


def load_json(path) -> tuple[dict[str, str], str]:
    """(mapping, preset) from a file written by save_json (or a bare {joint: bone} object)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise BoneMapError(f"{path}: cannot read bone map: {exc.strerror or exc}") from None
    except json.JSONDecodeError as exc:
        raise BoneMapError(f"{path}: not valid JSON (line {exc.lineno}: {exc.msg})") from None
    if isinstance(data, dict) and "bones" in data:
        if data.get("format", "tram-bone-map") != "tram-bone-map":
            raise BoneMapError(f"{path}: format {data.get('format')!r} is not a tram-bone-map")
        return check_map(data["bones"], where=str(path)), str(data.get("preset", ""))
    return check_map(data, where=str(path)), ""
