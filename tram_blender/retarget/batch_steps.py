"""The batch tool's motion options: clean-up, retargeting onto a character rig, engine exports.

Per take: every person's armature gets its contact flags stored, then (when asked) a cleaned
action, then a copy of the character rig per person with the motion baked onto it. Engine exports
(--unreal/--unity/--gltf) write the characters when a rig was given, else the take armatures.
"""

from __future__ import annotations

from pathlib import Path

import bpy

from ..cleanup.bake import CleanupOptions, cleanup
from ..scene import export
from ..scene.take_props import store_contacts
from . import bake, maps


def add_arguments(p) -> None:
    g = p.add_argument_group("motion")
    g.add_argument("--foot-lock", action="store_true", help="pin feet in contact (the result's contact flags)")
    g.add_argument("--filter", type=float, default=0.0, metavar="STRENGTH",
                   help="jitter filter strength 0..1 (0 = off)")
    g.add_argument("--filter-method", choices=("butterworth", "one_euro"), default="butterworth")
    g.add_argument("--floor-snap", action="store_true", help="move the body so soles in contact touch z = 0")
    g.add_argument("--retarget", metavar="RIG", help="character rig (.blend or .fbx) to bake the motion onto")
    g.add_argument("--rig-object", help="the armature's name in the rig file (default: its only armature)")
    g.add_argument("--bone-map", help="bone-map JSON for the rig (default: detected from bone names)")
    g.add_argument("--in-place", action="store_true", help="retargeted root stays above the rig's origin")
    g.add_argument("--unreal", help="FBX for Unreal ({take} placeholder rules as --fbx)")
    g.add_argument("--unity", help="FBX for Unity")
    g.add_argument("--gltf", help="glTF binary (.glb)")


def check_arguments(args) -> None:
    """Fail before any work on options that cannot succeed."""
    if not 0.0 <= args.filter <= 1.0:
        raise ValueError(f"--filter {args.filter}: the strength runs from 0 to 1")
    if args.retarget and Path(args.retarget).suffix.lower() not in (".blend", ".fbx"):
        raise ValueError(f"{args.retarget}: --retarget takes a .blend or .fbx rig")
    if args.retarget and not Path(args.retarget).is_file():
        raise ValueError(f"{args.retarget}: rig file not found")
    if args.bone_map:
        maps.load_json(args.bone_map)


def load_rig(path: str, name: str | None):
    """Bring the rig file's objects into the scene; returns its armature."""
    before = set(bpy.data.objects)
    if path.lower().endswith(".fbx"):
        bpy.ops.import_scene.fbx(filepath=path, anim_offset=0.0)
    else:
        with bpy.data.libraries.load(path, link=False) as (src, dst):
            dst.objects = list(src.objects)
        for obj in dst.objects:
            if obj is not None:
                bpy.context.scene.collection.objects.link(obj)
    new = [o for o in bpy.data.objects if o not in before]
    arms = [o for o in new if o.type == "ARMATURE" and (name is None or o.name.split(".")[0] == name)]
    if len(arms) != 1:
        found = ", ".join(o.name for o in new if o.type == "ARMATURE") or "none"
        raise ValueError(f"{path}: expected one armature{f' named {name}' if name else ''}, found {found}")
    return arms[0]


def apply(context, built, result, args, frame_offset: int) -> list:
    """Clean-up and retargeting for one built take; returns the character armatures (maybe none)."""
    people = [p for p in result.people if len(p.frames)]
    for person, arm in zip(people, built.armatures):
        store_contacts(arm, person.frames + frame_offset, person.contacts)
    if args.foot_lock or args.filter > 0 or args.floor_snap:
        options = CleanupOptions(foot_lock=args.foot_lock, filter_strength=args.filter,
                                 filter_method=args.filter_method, floor_snap=args.floor_snap)
        for arm in built.armatures:
            cleanup(context, arm, options)
    characters = []
    if args.retarget:
        custom = maps.load_json(args.bone_map) if args.bone_map else None
        for arm in built.armatures:
            rig = load_rig(args.retarget, args.rig_object)
            if custom:
                bake.store_map(rig, *custom)
            bake.retarget(context, arm, rig, in_place=args.in_place)
            characters.append(rig)
    return characters


def engine_exports(context, built, characters, args, output_path) -> list[str]:
    """output_path(template, suffix) -> path or None; returns the written files."""
    arms = characters or built.armatures
    camera = None if characters else built.camera
    written = []
    for template, engine in ((args.unreal, "unreal"), (args.unity, "unity")):
        path = output_path(template, ".fbx")
        if path:
            written.append(export.export_fbx(context, arms, camera, path, engine=engine))
    path = output_path(args.gltf, ".glb")
    if path:
        written.append(export.export_gltf(context, arms, path))
    return written
