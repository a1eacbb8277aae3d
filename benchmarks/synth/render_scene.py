"""Render one synthetic benchmark scene with Blender's Workbench engine (run as a child process).

  python benchmarks/synth/render_scene.py --settings JOB.json --out DIR        (PyPI bpy module)
  blender -b --python-exit-code 1 --python benchmarks/synth/render_scene.py -- --settings JOB.json --out DIR

JOB.json holds {"settings": SynthSettings fields, "motion_path": AMASS .npz}. The scene content is
decided by tram_engine.synth.plan (numpy); this script only builds it in Blender and renders three
passes: the textured colour video (H.264 MP4), flat-colour person masks (8-bit PNG, one per frame)
and metric depth on keyframes (Workbench's Z pass through the compositor into a float EXR; the Z
pass is planar depth along the camera axis, checked against ray casts in tests/engine/test_synth.py).
Then it writes gt.npz. Frame i of the video is Blender frame i (the scene starts at frame 0).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import bpy
import numpy as np

from tram_engine.conventions import opencv_to_blender_camera_rotation
from tram_engine.geometry import matrix_to_quat, quat_continuous
from tram_engine.synth import body, environment
from tram_engine.synth.plan import build_plan, ground_truth_arrays, write_npz
from tram_engine.synth.settings import SynthSettings, renderer_version

SKY = (0.62, 0.74, 0.88)
COLOUR_EXPOSURE = 0.6   # stops; Workbench's studio lighting alone renders the yard too dark
LINEAR_INTERPOLATION = 1


def srgb_to_linear(c):
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def log(message: str) -> None:
    print(f"synth: {message}", flush=True)


# ---------------------------------------------------------------------------------------------
# scene building


def setup_scene(settings: SynthSettings):
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.resolution_x, scene.render.resolution_y = settings.width, settings.height
    scene.render.resolution_percentage = 100
    scene.render.pixel_aspect_x = scene.render.pixel_aspect_y = 1.0
    fps = settings.fps
    if abs(fps - round(fps)) < 1e-6:
        scene.render.fps, scene.render.fps_base = round(fps), 1.0
    else:
        scene.render.fps = int(np.ceil(fps))
        scene.render.fps_base = scene.render.fps / fps
    scene.frame_start, scene.frame_end = 0, settings.frames - 1
    scene.render.dither_intensity = 0.0
    for prop in scene.render.bl_rna.properties:   # no date / render-time metadata: masks stay byte-identical
        if prop.identifier.startswith("use_stamp"):
            setattr(scene.render, prop.identifier, False)
    scene.display_settings.display_device = "sRGB"
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    scene.view_settings.exposure = 0.0
    scene.view_settings.gamma = 1.0
    scene.world = bpy.data.worlds.new("sky")
    return scene


def new_mesh(name, verts, faces, uvs=None, material_index=None, smooth=False):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(np.asarray(verts, dtype=np.float64).tolist(), [], [tuple(f) for f in faces])
    if uvs is not None:
        mesh.uv_layers.new(name="UVMap").data.foreach_set("uv", np.asarray(uvs, dtype=np.float32).ravel())
    if material_index is not None:
        mesh.polygons.foreach_set("material_index", np.asarray(material_index, dtype=np.int32))
    if smooth:
        mesh.shade_smooth()
    mesh.update()
    return mesh


def link(scene, name, mesh):
    obj = bpy.data.objects.new(name, mesh)
    scene.collection.objects.link(obj)
    return obj


def texture_material(name: str, image) -> bpy.types.Material:
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    tree = mat.node_tree
    node = tree.nodes.new("ShaderNodeTexImage")
    node.image = image
    node.interpolation = "Linear"
    tree.links.new(node.outputs["Color"], tree.nodes["Principled BSDF"].inputs["Base Color"])
    tree.nodes.active = node   # Workbench's texture colour mode shows the active image node
    return mat


def colour_material(name: str, srgb) -> bpy.types.Material:
    mat = bpy.data.materials.new(name)
    mat.diffuse_color = (*srgb_to_linear(srgb), 1.0)
    return mat


def box_geometry(box):
    """8 corners, 6 quads and per-loop UVs in metres / tile size (each face mapped on its plane)."""
    sx, sy, sz = np.asarray(box.size) / 2
    corners = np.array([[x, y, z] for z in (-sz, sz) for y in (-sy, sy) for x in (-sx, sx)])
    faces = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    planes = [(0, 1), (0, 1), (0, 2), (0, 2), (1, 2), (1, 2)]   # the two local axes of each face
    uvs = [(corners[i, list(axes)] / box.tile_m + box.uv_offset) for f, axes in zip(faces, planes) for i in f]
    c, s = np.cos(box.yaw), np.sin(box.yaw)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return corners @ rot.T + np.asarray(box.centre), faces, np.array(uvs)


def build_environment(scene, plan, tex_dir: Path):
    env = plan.env
    materials = {}
    for name, pixels in env.textures.items():
        path = tex_dir / f"{name}.png"
        environment.write_png(path, pixels)
        materials[name] = texture_material(name, bpy.data.images.load(str(path)))
    x0, y0, x1, y1 = env.floor
    floor_verts = np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]])
    floor = link(scene, "floor", new_mesh("floor", floor_verts, [(0, 1, 2, 3)],
                                          floor_verts[:, :2] / environment.GROUND_TILE_M))
    floor.data.materials.append(materials["ground"])
    objects = [floor]
    for i, box in enumerate(env.boxes):
        verts, faces, uvs = box_geometry(box)
        obj = link(scene, f"{box.kind}{i:02d}", new_mesh(f"{box.kind}{i:02d}", verts, faces, uvs))
        obj.data.materials.append(materials[box.texture])
        objects.append(obj)
    return objects


def keyframe_object(obj, locations: np.ndarray, quaternions: np.ndarray) -> None:
    """Location and quaternion keys on frames 0..F-1 through the 5.0 layered-action API."""
    obj.rotation_mode = "QUATERNION"
    action = bpy.data.actions.new(obj.name)
    slot = action.slots.new(id_type="OBJECT", name=obj.name)
    bag = action.layers.new("Layer").strips.new(type="KEYFRAME").channelbags.new(slot)
    n = len(locations)
    frames = np.arange(n, dtype=np.float32)
    for path, values in (("location", locations), ("rotation_quaternion", quaternions)):
        for i in range(values.shape[1]):
            fc = bag.fcurves.new(path, index=i)
            fc.keyframe_points.add(n)
            co = np.empty(2 * n, dtype=np.float32)
            co[0::2], co[1::2] = frames, values[:, i]
            fc.keyframe_points.foreach_set("co", co)
            fc.keyframe_points.foreach_set("interpolation", np.full(n, LINEAR_INTERPOLATION, dtype=np.int32))
            fc.update()
    anim = obj.animation_data_create()
    anim.action = action
    anim.action_slot = slot


def build_people(scene, plan):
    """One object per joint and person: the joint's parts, moved by the joint's world frame."""
    people = []
    for k, person in enumerate(plan.people):
        mats = {m: colour_material(f"p{k}_{m}", person.colours[m]) for m in body.MATERIALS}
        objects = []
        for j in sorted({p.joint for p in person.parts}):
            verts, faces, mat_index, offset = [], [], [], 0
            for part in (p for p in person.parts if p.joint == j):
                v, f = body.part_mesh(part)
                faces += [tuple(i + offset for i in face) for face in f]
                mat_index += [body.MATERIALS.index(part.material)] * len(f)
                verts.append(v)
                offset += len(v)
            mesh = new_mesh(f"p{k}_j{j:02d}", np.concatenate(verts), faces, material_index=mat_index, smooth=True)
            for m in body.MATERIALS:
                mesh.materials.append(mats[m])
            obj = link(scene, f"person{k}_joint{j:02d}", mesh)
            quats = quat_continuous(matrix_to_quat(person.global_rotations[:, j]), axis=0)
            keyframe_object(obj, person.joints[:, j], quats)
            objects.append(obj)
        people.append(objects)
    return people


def build_camera(scene, plan):
    s = plan.settings
    data = bpy.data.cameras.new("camera")
    fit, size_px = ("HORIZONTAL", s.width) if s.width >= s.height else ("VERTICAL", s.height)
    data.sensor_fit = fit
    data.sensor_width = data.sensor_height = 36.0
    data.lens = plan.K[0, 0] * 36.0 / size_px
    # Blender's image plane spans [0, W]; OpenCV's pixel i is centred at i, i.e. at i + 0.5 there.
    data.shift_x = -((plan.K[0, 2] + 0.5) - s.width / 2.0) / size_px
    data.shift_y = ((plan.K[1, 2] + 0.5) - s.height / 2.0) / size_px
    data.clip_start, data.clip_end = 0.05, 1000.0
    cam = bpy.data.objects.new("camera", data)
    scene.collection.objects.link(cam)
    scene.camera = cam
    R_bl = opencv_to_blender_camera_rotation(plan.cam_R)
    if np.all(R_bl == R_bl[0]) and np.all(plan.cam_T == plan.cam_T[0]):
        cam.rotation_mode = "QUATERNION"
        cam.rotation_quaternion = matrix_to_quat(R_bl[0])
        cam.location = plan.cam_T[0]
    else:
        keyframe_object(cam, plan.cam_T, quat_continuous(matrix_to_quat(R_bl), axis=0))
    return cam


# ---------------------------------------------------------------------------------------------
# passes


def render_colour(scene, plan, out: Path) -> None:
    shading = scene.display.shading
    shading.light = "STUDIO"
    shading.studio_light = "studio.sl"
    shading.use_world_space_lighting = True   # lighting must not turn with the camera
    shading.studiolight_rotate_z = plan.studio_rotation
    shading.color_type = "TEXTURE"
    shading.show_shadows = True
    shading.shadow_intensity = 0.45
    shading.show_cavity = False
    shading.show_specular_highlight = False
    shading.show_object_outline = False
    scene.display.light_direction = tuple(plan.shadow_direction)
    scene.display.render_aa = "8"
    scene.view_settings.exposure = COLOUR_EXPOSURE
    scene.world.color = tuple(srgb_to_linear(SKY))
    ims = scene.render.image_settings
    ims.media_type = "VIDEO"
    ims.file_format = "FFMPEG"
    ff = scene.render.ffmpeg
    ff.format, ff.codec = "MPEG4", "H264"
    ff.constant_rate_factor, ff.ffmpeg_preset = "HIGH", "GOOD"
    ff.gopsize = max(1, round(plan.settings.fps))
    ff.audio_codec = "NONE"
    scene.render.filepath = str(out / "video.mp4")
    bpy.ops.render.render(animation=True)


def render_masks(scene, plan, env_objects, people, out: Path) -> np.ndarray:
    """Flat colours: the environment black, person k grey level k; returns (F,H,W) person indices."""
    shading = scene.display.shading
    shading.light = "FLAT"
    shading.color_type = "OBJECT"
    shading.show_shadows = False
    scene.display.render_aa = "OFF"   # a pixel shows whatever covers its centre
    scene.view_settings.exposure = 0.0
    scene.world.color = (0.0, 0.0, 0.0)
    for obj in env_objects:
        obj.color = (0.0, 0.0, 0.0, 1.0)
    levels = plan.mask_levels()
    for objects, level in zip(people, levels):
        grey = float(srgb_to_linear(level / 255.0))
        for obj in objects:
            obj.color = (grey, grey, grey, 1.0)
    ims = scene.render.image_settings
    ims.media_type = "IMAGE"
    ims.file_format = "PNG"
    ims.color_mode = "BW"
    ims.color_depth = "8"
    ims.compression = 90
    mask_dir = out / "masks"
    mask_dir.mkdir()
    scene.render.filepath = str(mask_dir / "######")
    bpy.ops.render.render(animation=True)
    s = plan.settings
    masks = np.zeros((s.frames, s.height, s.width), dtype=np.uint8)
    for i in range(s.frames):
        value = read_image(mask_dir / f"{i:06d}.png")[..., 0] * 255.0
        nearest = np.argmin(np.abs(value[..., None] - levels.astype(np.float64)), axis=-1) + 1
        masks[i] = np.where(value >= levels[0] / 2.0, nearest, 0)
    return masks


def render_depth(scene, plan, work: Path) -> np.ndarray:
    """Workbench Z pass on the keyframes; 0 where no surface is hit."""
    scene.view_layers[0].use_pass_z = True
    tree = bpy.data.node_groups.new("depth", "CompositorNodeTree")
    tree.interface.new_socket("Image", in_out="OUTPUT", socket_type="NodeSocketColor")
    layers = tree.nodes.new("CompositorNodeRLayers")
    output = tree.nodes.new("NodeGroupOutput")
    tree.links.new(layers.outputs["Depth"], output.inputs[0])
    scene.compositing_node_group = tree
    scene.render.use_compositing = True
    ims = scene.render.image_settings
    ims.media_type = "IMAGE"
    ims.file_format = "OPEN_EXR"
    ims.color_mode = "RGB"
    ims.color_depth = "32"
    far = scene.camera.data.clip_end
    s = plan.settings
    depth = np.zeros((len(plan.keyframes), s.height, s.width), dtype=np.float32)
    for i, frame in enumerate(plan.keyframes):
        scene.frame_set(int(frame))
        scene.render.filepath = str(work / f"depth_{frame:06d}.exr")
        bpy.ops.render.render(write_still=True)
        z = read_image(Path(scene.render.filepath))[..., 0]
        depth[i] = np.where(z < 0.999 * far, z, 0.0)
    return depth


def read_image(path: Path) -> np.ndarray:
    """(H,W,C) float32, top row first."""
    image = bpy.data.images.load(str(path))
    w, h = image.size
    pixels = np.empty(w * h * image.channels, dtype=np.float32)
    image.pixels.foreach_get(pixels)
    bpy.data.images.remove(image)
    return pixels.reshape(h, w, -1)[::-1]


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--settings", required=True, help="job JSON: settings and motion_path")
    parser.add_argument("--out", required=True, help="scene folder to write (created)")
    args = parser.parse_args(argv)
    job = json.loads(Path(args.settings).read_text())
    settings = SynthSettings.from_dict(job["settings"])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    timings = {}
    t0 = time.perf_counter()
    plan = build_plan(settings, job["motion_path"])
    timings["plan_s"] = time.perf_counter() - t0

    t = time.perf_counter()
    scene = setup_scene(settings)
    tex_dir = out / "textures"
    tex_dir.mkdir()
    env_objects = build_environment(scene, plan, tex_dir)
    people = build_people(scene, plan)
    build_camera(scene, plan)
    timings["build_s"] = time.perf_counter() - t
    log(f"scene built: {len(env_objects)} static objects, {len(plan.people)} people, {settings.frames} frames")

    t = time.perf_counter()
    render_colour(scene, plan, out)
    timings["colour_s"] = time.perf_counter() - t
    log(f"colour video in {timings['colour_s']:.1f} s")
    t = time.perf_counter()
    masks = render_masks(scene, plan, env_objects, people, out)
    timings["masks_s"] = time.perf_counter() - t
    log(f"masks in {timings['masks_s']:.1f} s")
    t = time.perf_counter()
    work = out / "_depth"
    work.mkdir()
    depth = render_depth(scene, plan, work)
    shutil.rmtree(work)
    timings["depth_s"] = time.perf_counter() - t
    log(f"depth on {len(plan.keyframes)} keyframes in {timings['depth_s']:.1f} s")

    t = time.perf_counter()
    write_npz(out / "gt.npz", ground_truth_arrays(plan, masks, depth))
    (out / "settings.json").write_text(json.dumps(settings.to_dict(), indent=2, sort_keys=True) + "\n")
    timings["write_s"] = time.perf_counter() - t
    timings["total_s"] = time.perf_counter() - t0
    info = {"renderer_version": renderer_version(), "blender": bpy.app.version_string,
            "engine": "BLENDER_WORKBENCH", "timings": timings}
    (out / "render_info.json").write_text(json.dumps(info, indent=2) + "\n")
    log(f"done in {timings['total_s']:.1f} s")
    return 0


if __name__ == "__main__":
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    sys.exit(main(argv))
