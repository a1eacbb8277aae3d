"""Everything a synthetic scene contains, decided in numpy before Blender is involved.

The bpy script (benchmarks/synth/render_scene.py) turns a ScenePlan into objects and keyframes;
the ground truth comes from the same arrays, so what is rendered and what is written agree by
construction. All randomness comes from one numpy SeedSequence per scene seed.
"""

from __future__ import annotations

import io
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..skeleton import forward_kinematics, template_rest_joints
from . import body, camera_paths, environment, motion
from .settings import SynthSettings

PERSON_SPACING_M = 2.5
# "crossing": person 0 and 1 walk towards each other on lines this far apart (one passes in front of
# the other, seen by the static camera looking across person 0's path), the others cut across at
# these angles to person 0's path, all crossing the middle around mid-take. "leave-return": person 0
# walks out of the picture and back (the others cross while he is away).
CROSSING_LANE_M = 1.0
CROSSING_ANGLES = (0.0, np.pi, np.radians(65.0), np.radians(-115.0))


@dataclass
class PersonPlan:
    height: float
    rest_joints: np.ndarray    # (24,3) canonical, pelvis at the origin
    rotations: np.ndarray      # (F,24,3,3) 0 = global orientation in the world, 1..23 parent-relative
    transl: np.ndarray         # (F,3) SMPL `transl` (the root position: the rest pelvis is at 0)
    joints: np.ndarray         # (F,24,3) world
    global_rotations: np.ndarray   # (F,24,3,3) each joint's frame in the world (drives the parts)
    contacts: np.ndarray       # (F,2) bool
    parts: list
    colours: dict              # material -> sRGB


@dataclass
class ScenePlan:
    settings: SynthSettings
    K: np.ndarray
    cam_R: np.ndarray          # (F,3,3) camera-to-world, OpenCV axes
    cam_T: np.ndarray          # (F,3) camera centre
    people: list
    env: environment.Environment
    keyframes: np.ndarray
    studio_rotation: float     # radians about +Z of Workbench's world-space studio light
    shadow_direction: np.ndarray   # (3,) unit vector towards the shadow-casting light

    def mask_levels(self) -> np.ndarray:
        """8-bit value of person k (1-based) in the mask PNGs: round(255 k / P)."""
        P = len(self.people)
        return np.round(255.0 * np.arange(1, P + 1) / P).astype(np.uint8)


def build_plan(settings: SynthSettings, motion_path: str | Path) -> ScenePlan:
    s = settings
    # A fifth stream for the clothes' print, so the other four draw what they drew before it existed.
    streams = [np.random.default_rng(seq) for seq in np.random.SeedSequence(s.seed).spawn(5)]
    rng_people, rng_camera, rng_env, rng_look, rng_print = streams
    clip = motion.load_amass(motion_path)
    yaw0 = rng_people.uniform(0, 2 * np.pi)
    people = []
    for k in range(s.num_people):
        height = float(rng_people.uniform(1.6, 1.85))
        yaw = yaw0 + (rng_people.uniform(-0.4, 0.4) if k else 0.0)
        start = (k * PERSON_SPACING_M * np.array([-np.sin(yaw0), np.cos(yaw0)])
                 + (rng_people.uniform(-0.5, 0.5, 2) if k else 0.0))
        R, t = motion.person_motion(clip, s.frames, s.fps, height, rng_people, yaw, start)
        if s.preset == "crossing" or (s.preset == "leave-return" and k):
            R, t = _crossing_path(R, t, yaw0, k)
        elif s.preset == "leave-return":
            R, t = _out_and_back(R, t, yaw0)
        rest = template_rest_joints(height)
        parts = body.body_parts(rest, height, rng_print)
        joints, G = forward_kinematics(rest, R, t)
        t = t - [0.0, 0.0, body.lowest_point(parts, joints, G).min()]
        joints, G = forward_kinematics(rest, R, t)   # recomputed so the GT invariant holds bit for bit
        contacts = body.foot_contacts(parts, joints, G, s.fps)
        people.append(PersonPlan(height, rest, R, t, joints, G, contacts, parts,
                                  body.appearance(rng_look, rng_print)))
    K = camera_paths.intrinsics(s.focal, s.width, s.height)
    roots = np.stack([p.joints[:, 0] for p in people])
    cam_R, cam_T = camera_paths.camera_track(s.preset, roots, people[0].height, K,
                                             s.width, s.height, s.fps, rng_camera)
    env = environment.layout(rng_env, [p.joints[:, 0, :2] for p in people], cam_T[:, :2])
    keyframes = np.arange(0, s.frames, s.keyframe_every)
    azimuth, elevation = rng_look.uniform(0, 2 * np.pi), rng_look.uniform(0.6, 1.1)
    shadow = np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)])
    return ScenePlan(s, K, cam_R, cam_T, people, env, keyframes, float(rng_look.uniform(-np.pi, np.pi)), shadow)


def _crossing_path(R: np.ndarray, t: np.ndarray, yaw0: float, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Turn person k's walk to CROSSING_ANGLES[k] from yaw0 and centre it so the mid-take position is
    on a lane through the origin (the pair of opposite walkers one lane apart)."""
    travel = t[-1, :2] - t[0, :2]
    yaw = yaw0 + CROSSING_ANGLES[k % len(CROSSING_ANGLES)] - np.arctan2(travel[1], travel[0])
    turn = motion.yaw_matrices(yaw)
    R = R.copy()
    R[:, 0] = turn @ R[:, 0]
    t = t @ turn.T
    lane = CROSSING_LANE_M * (k == 1) * np.array([-np.sin(yaw0), np.cos(yaw0)])
    t[:, :2] += lane - t[len(t) // 2, :2]
    return R, t


def _out_and_back(R: np.ndarray, t: np.ndarray, yaw0: float) -> tuple[np.ndarray, np.ndarray]:
    """Person 0 of "leave-return": walks along yaw0 for half the take, out of the picture, turns
    round there (unseen) and walks back, with the first half's steps again. The walk starts a
    tenth of its length before the origin, so the far end is nine tenths of it beyond."""
    n = len(t)
    half = n // 2
    travel = t[half - 1, :2] - t[0, :2]
    turn = motion.yaw_matrices(yaw0 - np.arctan2(travel[1], travel[0]))
    R = R.copy()
    R[:, 0] = turn @ R[:, 0]
    t = t @ turn.T
    heading = np.array([np.cos(yaw0), np.sin(yaw0)])
    t[:, :2] += -0.1 * np.linalg.norm(travel) * heading - t[0, :2]
    back = motion.yaw_matrices(np.pi)
    out_R, out_t = R.copy(), t.copy()
    out_R[half:, 0] = back @ R[:n - half, 0]
    out_t[half:] = (t[:n - half] - t[0]) @ back.T + [*t[half - 1, :2], 0.0]
    out_t[half:, 2] = t[:n - half, 2]
    return out_R, out_t


def ground_truth_arrays(plan: ScenePlan, masks: np.ndarray, depth: np.ndarray) -> dict:
    """The gt.npz content (see tram_engine.synth.generate.GroundTruth)."""
    s = plan.settings
    stack = lambda name: np.stack([getattr(p, name) for p in plan.people])
    return {
        "K": plan.K,
        "cam_R": plan.cam_R,
        "cam_T": plan.cam_T,
        "fps": np.float64(s.fps),
        "image_size": np.array([s.width, s.height]),
        "joints_world": stack("joints"),
        "root_world": stack("joints")[:, :, 0],
        "transl": stack("transl"),
        "rotations": stack("rotations"),
        "rest_joints": stack("rest_joints"),
        "heights": np.array([p.height for p in plan.people]),
        "contacts": stack("contacts"),
        "masks": masks,
        "mask_levels": plan.mask_levels(),
        "keyframes": plan.keyframes,
        "depth": depth,
        "boxes": np.stack([b.as_row() for b in plan.env.boxes]),
        "box_is_wall": np.array([b.kind == "wall" for b in plan.env.boxes]),
        "floor": np.array(plan.env.floor),
        "settings_json": np.array(s.canonical_json()),
    }


def write_npz(path: str | Path, arrays: dict) -> None:
    """np.savez_compressed with fixed zip timestamps, so equal arrays give equal bytes."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, value in arrays.items():
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.asanyarray(value), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, buf.getvalue())
