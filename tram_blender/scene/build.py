"""Build (or rebuild) one take in the Blender scene from a loaded result.

Everything a take creates lives in one collection tagged with the take name. A new import is
built completely before the previous import of the same take is removed, and a failure removes
whatever the new build had created: the scene is never left half-changed.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import bpy
import numpy as np
from mathutils import Matrix

from .._engine import skeleton
from . import rig_math
from .actions import ActionWriter
from .take_props import TAKE_PROP, store_contacts

NAMES = skeleton.SMPL_JOINT_NAMES


@dataclass
class BuildOptions:
    frame_offset: int = 1            # scene frame of video frame 0 (a strip's frame_start)
    set_scene: bool = True           # fps, frame range, resolution, units, active camera
    background_video: bool = True
    ground: bool = True
    smpl_model_path: str = ""        # optional: skinned SMPL mesh per person
    take: str = ""                   # default: the result's take name


@dataclass
class BuiltTake:
    take: str
    collection: bpy.types.Collection
    camera: bpy.types.Object
    armatures: list = field(default_factory=list)
    meshes: list = field(default_factory=list)
    warnings: list = field(default_factory=list)


class _Created:
    """IDs made by one build, with the names they should carry once the old take is gone."""

    def __init__(self):
        self.items: list[tuple[bpy.types.ID, str]] = []

    def add(self, datablock, name: str):
        self.items.append((datablock, name))
        return datablock

    def remove_all(self):
        for datablock, _ in reversed(self.items):
            _remove_id(datablock)
        self.items.clear()

    def rename(self):
        for datablock, name in self.items:
            try:
                datablock.name = name
            except ReferenceError:
                pass


def take_name(result, options: BuildOptions) -> str:
    return options.take or result.take or Path(result.source.video).stem or "take"


def build_take(context, result, options: BuildOptions | None = None) -> BuiltTake:
    options = options or BuildOptions()
    scene = context.scene
    take = take_name(result, options)
    created = _Created()
    previous_mode_object = context.view_layer.objects.active
    try:
        collection = created.add(bpy.data.collections.new(f"TRAM {take}"), f"TRAM {take}")
        collection[TAKE_PROP] = take
        scene.collection.children.link(collection)
        built = BuiltTake(take=take, collection=collection, camera=None)
        built.camera = _build_camera(result, take, collection, options, created)
        smpl = _load_smpl(options, built)
        for person in result.people:
            if len(person.frames) == 0:
                continue
            arm = _build_armature(context, person, take, collection, options, created)
            built.armatures.append(arm)
            if smpl is not None and person.body_model == "smpl":
                built.meshes.append(_build_mesh(person, smpl, arm, take, collection, created))
        if options.ground:
            _build_ground(result, take, collection, created)
    except BaseException:
        created.remove_all()
        context.view_layer.objects.active = previous_mode_object if _alive(previous_mode_object) else None
        raise
    for old in [c for c in bpy.data.collections if c.get(TAKE_PROP) == take and c != collection]:
        remove_take_collection(old)
    created.rename()
    if options.set_scene:
        _set_scene(scene, result, built.camera, options)
    return built


def _alive(datablock) -> bool:
    try:
        return datablock is not None and datablock.name is not None
    except ReferenceError:
        return False


def _remove_id(datablock) -> None:
    try:
        kind = type(datablock).__name__
        store = {
            "Object": bpy.data.objects, "Armature": bpy.data.armatures, "Camera": bpy.data.cameras,
            "Mesh": bpy.data.meshes, "Action": bpy.data.actions, "MovieClip": bpy.data.movieclips,
            "Collection": bpy.data.collections,
        }.get(kind)
        if store is not None:
            store.remove(datablock)
    except ReferenceError:
        pass


def remove_take_collection(collection: bpy.types.Collection) -> None:
    """Delete a take's collection with its objects, their data, actions and movie clip."""
    actions, data, clips = [], [], []
    for obj in list(collection.all_objects):
        for owner in (obj, obj.data):       # a camera's data holds its lens animation
            if owner is not None and owner.animation_data and owner.animation_data.action:
                actions.append(owner.animation_data.action)
        if obj.data is not None:
            data.append(obj.data)
        if obj.type == "CAMERA":
            clips.extend(bg.clip for bg in obj.data.background_images if bg.clip is not None)
        bpy.data.objects.remove(obj)
    for datablock in data + actions + clips:
        if datablock.users == 0 or (isinstance(datablock, bpy.types.Action) and datablock.users <= 1):
            _remove_id(datablock)
    bpy.data.collections.remove(collection)


def _build_camera(result, take, collection, options, created):
    src, cam = result.source, result.camera
    name = f"{take}_camera"
    data = created.add(bpy.data.cameras.new(name), name)
    lens = rig_math.camera_lens(cam.intrinsics, src.width, src.height)
    data.sensor_fit = lens["sensor_fit"]
    data.sensor_width = lens["sensor_width"]
    data.sensor_height = lens["sensor_height"]
    data.lens = lens["lens"]
    data.shift_x = lens["shift_x"]
    data.shift_y = lens["shift_y"]
    data.clip_start, data.clip_end = 0.01, 1000.0
    obj = created.add(bpy.data.objects.new(name, data), name)
    collection.objects.link(obj)
    obj.rotation_mode = "QUATERNION"
    frames = np.arange(src.frame_range[0], src.frame_range[1]) + options.frame_offset
    writer = ActionWriter(obj, name)
    created.add(writer.action, name)
    writer.write("location", frames, cam.t, group="camera")
    writer.write("rotation_quaternion", frames, rig_math.camera_quaternions(cam.R), group="camera")
    obj.location = tuple(cam.t[0])
    if cam.focal_scale is not None:        # a zoom: the lens follows the focal frame by frame
        lens_writer = ActionWriter(data, f"{name}_lens")
        created.add(lens_writer.action, f"{name}_lens")
        lens_writer.write("lens", frames, lens["lens"] * np.asarray(cam.focal_scale, dtype=np.float64), group="lens")
    video, first = background_video(result)
    if options.background_video and video:
        clip = created.add(bpy.data.movieclips.load(video), Path(video).name)
        clip.frame_start = options.frame_offset + first
        data.show_background_images = True
        bg = data.background_images.new()
        bg.source = "MOVIE_CLIP"
        bg.clip = clip
        bg.alpha = 1.0
        bg.display_depth = "BACK"
        bg.frame_method = "FIT"
    return obj


def background_video(result) -> tuple[str | None, int]:
    """(the video the camera matches, the video frame its first frame shows), or (None, 0): for
    fisheye footage the undistorted copy the engine wrote, where it is still there."""
    lens = result.extra.get("lens") if isinstance(result.extra, dict) else None
    undistorted = lens.get("undistorted_video") if isinstance(lens, dict) else None
    if undistorted and os.path.isfile(undistorted):
        return undistorted, int(lens.get("undistorted_first_frame", 0))
    video = result.source.video
    return (video, 0) if video and os.path.isfile(video) else (None, 0)


def _build_armature(context, person, take, collection, options, created):
    label = person.name or f"person_{person.track_id}"
    name = f"{take}_{label}"
    arm = created.add(bpy.data.armatures.new(name), name)
    obj = created.add(bpy.data.objects.new(name, arm), name)
    collection.objects.link(obj)
    obj[TAKE_PROP] = take
    obj["tram_track_id"] = int(person.track_id)
    rest = rig_math.rest_joints_zup(person.rest_joints)
    heads, tails, frames_B = rig_math.bone_rest_frames(rest)
    view_layer = context.view_layer
    view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    try:
        bones = []
        for j, bone_name in enumerate(NAMES):
            eb = arm.edit_bones.new(bone_name)
            length = float(np.linalg.norm(tails[j] - heads[j]))
            eb.head = (0.0, 0.0, 0.0)
            eb.tail = (0.0, length, 0.0)
            M = np.eye(4)
            M[:3, :3] = frames_B[j]
            M[:3, 3] = heads[j]
            eb.matrix = Matrix(M.tolist())
            eb.use_connect = False
            bones.append(eb)
        for j, eb in enumerate(bones):
            if rig_math.PARENTS[j] >= 0:
                eb.parent = bones[rig_math.PARENTS[j]]
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")
    view_layer.update()
    # Use the rest frames as Blender stored them (float32), so keys match the evaluated rig.
    B = np.array([np.array(arm.bones[n].matrix_local)[:3, :3] for n in NAMES])
    J_rest = np.array([np.array(arm.bones[n].head_local) for n in NAMES])
    for pose_bone in obj.pose.bones:
        pose_bone.rotation_mode = "QUATERNION"
    quats, root_loc = rig_math.pose_bone_channels(person.rotations, person.joints_world, J_rest, B)
    frames = np.asarray(person.frames) + options.frame_offset
    action_name = name
    writer = ActionWriter(obj, action_name)
    created.add(writer.action, action_name)
    for j, bone_name in enumerate(NAMES):
        writer.write(f'pose.bones["{bone_name}"].rotation_quaternion', frames, quats[:, j], group=bone_name)
    writer.write(f'pose.bones["{NAMES[0]}"].location', frames, root_loc, group=NAMES[0])
    store_contacts(obj, frames, person.contacts)     # foot locking in the panel reads them
    arm.display_type = "STICK"
    obj.show_in_front = True
    return obj


def _load_smpl(options: BuildOptions, built: BuiltTake):
    if not options.smpl_model_path:
        return None
    from .._engine import smpl_model

    try:
        return smpl_model.load_smpl_model(options.smpl_model_path)
    except smpl_model.SmplModelError as exc:
        built.warnings.append(f"no SMPL mesh: {exc}")
        return None


def _build_mesh(person, smpl, arm_obj, take, collection, created):
    name = f"{arm_obj.name}_body"
    betas = np.asarray(person.betas, dtype=np.float64).mean(axis=0)
    verts = smpl.shaped_vertices(betas) @ rig_math.A_YUP.T
    mesh = created.add(bpy.data.meshes.new(name), name)
    mesh.from_pydata(verts.tolist(), [], smpl.faces.tolist())
    mesh.update()
    obj = created.add(bpy.data.objects.new(name, mesh), name)
    collection.objects.link(obj)
    for j, bone_name in enumerate(NAMES):
        group = obj.vertex_groups.new(name=bone_name)
        weights = smpl.weights[:, j]
        for value in np.unique(np.round(weights[weights > 1e-4], 6)):
            idx = np.flatnonzero(np.isclose(np.round(weights, 6), value))
            group.add(idx.tolist(), float(value), "REPLACE")
    modifier = obj.modifiers.new("Armature", "ARMATURE")
    modifier.object = arm_obj
    obj.parent = arm_obj
    return obj


def _build_ground(result, take, collection, created):
    points = [np.asarray(result.camera.t)[:, :2]]
    points += [np.asarray(p.joints_world)[:, 0, :2] for p in result.people if len(p.frames)]
    xy = np.concatenate(points)
    lo, hi = xy.min(0) - 2.0, xy.max(0) + 2.0
    name = f"{take}_ground"
    mesh = created.add(bpy.data.meshes.new(name), name)
    corners = [(lo[0], lo[1], 0.0), (hi[0], lo[1], 0.0), (hi[0], hi[1], 0.0), (lo[0], hi[1], 0.0)]
    mesh.from_pydata(corners, [], [(0, 1, 2, 3)])
    mesh.update()
    obj = created.add(bpy.data.objects.new(name, mesh), name)
    collection.objects.link(obj)
    obj.display_type = "WIRE"
    obj.hide_render = True
    return obj


def _set_scene(scene, result, camera, options):
    src = result.source
    fps, base = rig_math.fps_to_blender(src.fps)
    scene.render.fps, scene.render.fps_base = fps, base
    scene.frame_start = src.frame_range[0] + options.frame_offset
    scene.frame_end = src.frame_range[1] - 1 + options.frame_offset
    scene.render.resolution_x, scene.render.resolution_y = int(src.width), int(src.height)
    scene.render.resolution_percentage = 100
    scene.render.pixel_aspect_x = scene.render.pixel_aspect_y = 1.0
    scene.unit_settings.system = "METRIC"
    scene.unit_settings.scale_length = 1.0
    scene.camera = camera
