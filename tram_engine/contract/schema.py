"""Result file schema, version 2 (version 1: the same without camera/focal_scale).

Layout: one uncompressed .npz (a zip of .npy arrays, readable without pickle) with

  header                      uint8 (n,)  UTF-8 JSON, see `Result.header_dict`
  camera/intrinsics           float (4,)  fx, fy, cx, cy in source-video pixels
  camera/R                    float (F,3,3) camera-to-world rotation, OpenCV camera axes
  camera/t                    float (F,3) camera centre in the world, metres
  camera/valid                bool  (F,)  False where no pose could be estimated (pose held)
  camera/focal_scale          float (F,)  optional (version 2): each frame's focal over intrinsics' (a zoom)
  people/<k>/frames           int   (M,)  video frame indices (0-based) with a body estimate
  people/<k>/global_orient_world float (M,3,3) SMPL global orientation in the world
  people/<k>/global_orient_cam   float (M,3,3) the same in the camera frame
  people/<k>/body_pose        float (M,23,3,3) SMPL joint rotations 1..23 (parent-relative)
  people/<k>/betas            float (M,10) SMPL shape (zeros for a skeleton-only body)
  people/<k>/transl_world     float (M,3) SMPL `transl` in the world
  people/<k>/transl_cam       float (M,3) SMPL `transl` in the camera frame
  people/<k>/joints_world     float (M,24,3) the 24 SMPL joints in the world
  people/<k>/joints_cam       float (M,24,3) the same in the camera frame
  people/<k>/confidence       float (M,)  0..1
  people/<k>/contacts         bool  (M,2) left foot, right foot on the ground
  people/<k>/rest_joints      float (24,3) rest skeleton in SMPL's canonical frame (Y up)

F = frame_range[1] - frame_range[0]: camera row i is video frame frame_range[0] + i.
The invariant that lets a consumer build an armature without an SMPL file:
  joints_world = FK(rest_joints, [global_orient_world, body_pose], transl_world)
(tram_engine.skeleton.forward_kinematics). Conventions: tram_engine.conventions.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..conventions import intrinsics_per_frame

FORMAT_NAME = "tram-result"
# 2 adds camera/focal_scale (a zoom). A file is written with the lowest version that holds it, so a
# reader of version 1 still reads every file without a zoom.
FORMAT_VERSION = 2
STAGES = ("video", "people", "camera", "scale", "body", "world")


class ResultFileError(ValueError):
    """A result file (or official TRAM folder) that cannot be used; the message names file and field."""


@dataclass
class Source:
    video: str
    fps: float
    width: int
    height: int
    frame_count: int
    frame_range: tuple[int, int]
    capture_fps: float | None = None   # the rate it was filmed at, where it plays at another (slow motion)

    @property
    def num_frames(self) -> int:
        return self.frame_range[1] - self.frame_range[0]

    @property
    def clock_fps(self) -> float:
        """Frames per second of real time: what speeds are measured by."""
        return float(self.capture_fps or self.fps or 30.0)


@dataclass
class CameraTrack:
    intrinsics: np.ndarray            # (4,) fx, fy, cx, cy
    R: np.ndarray                     # (F,3,3) camera-to-world
    t: np.ndarray                     # (F,3) camera centre
    valid: np.ndarray                 # (F,) bool
    static: bool = False
    scale: float = 1.0
    scale_source: str = "unknown"     # e.g. "metric-depth:zoed_n", "people", "gt", "none"
    focal_source: str = "unknown"     # "user", "estimated:<how>", "default", "fisheye:<how>"
    focal_scale: np.ndarray | None = None   # (F,) each frame's focal over intrinsics' (a zoom); None: fixed

    def intrinsics_at(self, rows) -> np.ndarray:
        """(M,4) fx, fy, cx, cy of the camera rows `rows` (frame index - frame_range[0])."""
        return intrinsics_per_frame(self.intrinsics, self.focal_scale, rows)


@dataclass
class PersonTrack:
    track_id: int
    frames: np.ndarray                # (M,) int
    global_orient_world: np.ndarray   # (M,3,3)
    global_orient_cam: np.ndarray     # (M,3,3)
    body_pose: np.ndarray             # (M,23,3,3)
    betas: np.ndarray                 # (M,10)
    transl_world: np.ndarray          # (M,3)
    transl_cam: np.ndarray            # (M,3)
    joints_world: np.ndarray          # (M,24,3)
    joints_cam: np.ndarray            # (M,24,3)
    confidence: np.ndarray            # (M,)
    contacts: np.ndarray              # (M,2) bool
    rest_joints: np.ndarray           # (24,3)
    body_model: str = "smpl"          # "smpl" (betas meaningful) or "skeleton"
    name: str = ""

    @property
    def rotations(self) -> np.ndarray:
        """(M,24,3,3): world global orientation followed by the 23 body-joint rotations."""
        return np.concatenate([self.global_orient_world[:, None], self.body_pose], axis=1)


@dataclass
class Result:
    source: Source
    camera: CameraTrack
    people: list[PersonTrack]
    take: str = ""
    engine_version: str = ""
    backends: dict[str, str] = field(default_factory=dict)
    settings: dict[str, Any] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)   # free-form provenance (e.g. keyframe scales)


# Field specs: name -> (shape with symbols, kind). 'f' float, 'i' integer, 'b' bool.
CAMERA_FIELDS = {
    "intrinsics": ((4,), "f"),
    "R": (("F", 3, 3), "f"),
    "t": (("F", 3), "f"),
    "valid": (("F",), "b"),
}
PERSON_FIELDS = {
    "frames": (("M",), "i"),
    "global_orient_world": (("M", 3, 3), "f"),
    "global_orient_cam": (("M", 3, 3), "f"),
    "body_pose": (("M", 23, 3, 3), "f"),
    "betas": (("M", 10), "f"),
    "transl_world": (("M", 3), "f"),
    "transl_cam": (("M", 3), "f"),
    "joints_world": (("M", 24, 3), "f"),
    "joints_cam": (("M", 24, 3), "f"),
    "confidence": (("M",), "f"),
    "contacts": (("M", 2), "b"),
    "rest_joints": ((24, 3), "f"),
}
ROTATION_FIELDS = ("global_orient_world", "global_orient_cam", "body_pose")
