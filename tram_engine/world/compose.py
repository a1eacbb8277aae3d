"""Compose camera-frame bodies into the world (numpy-only)."""

from __future__ import annotations

import numpy as np

from ..contract.schema import PersonTrack, Result
from ..skeleton import LEFT_FOOT_JOINTS, RIGHT_FOOT_JOINTS, forward_kinematics

# The SMPL toe joint sits above the sole; this is how far, so that the floor meets the soles.
SOLE_BELOW_FOOT_JOINTS_M = 0.02


def compose_person(track_id: int, frames: np.ndarray, rotmats_cam: np.ndarray, transl_cam: np.ndarray,
                   rest_joints: np.ndarray, cam_R: np.ndarray, cam_t: np.ndarray,
                   betas: np.ndarray | None = None, confidence: np.ndarray | None = None,
                   contacts: np.ndarray | None = None, body_model: str = "smpl", name: str = "") -> PersonTrack:
    """A person track in the world from SMPL parameters in the camera frame.

    rotmats_cam (M,24,3,3): SMPL rotations with the global orientation in the camera frame.
    transl_cam (M,3): SMPL `transl` in the camera frame. cam_R, cam_t (M,...): camera-to-world
    pose of each of the person's frames. With J0 the rest pelvis:
      global_orient_world = R_wc @ R_root
      transl_world = R_wc @ (J0 + transl_cam) + C - J0
    """
    frames = np.asarray(frames, dtype=np.int64)
    Rc = np.asarray(rotmats_cam, dtype=np.float64)
    tc = np.asarray(transl_cam, dtype=np.float64)
    J = np.asarray(rest_joints, dtype=np.float64)
    R_wc = np.asarray(cam_R, dtype=np.float64)
    C = np.asarray(cam_t, dtype=np.float64)
    M = len(frames)
    joints_cam, _ = forward_kinematics(J, Rc, tc)
    joints_world = np.einsum("mij,mkj->mki", R_wc, joints_cam) + C[:, None, :]
    go_world = R_wc @ Rc[:, 0]
    J0 = J[0]
    transl_world = np.einsum("mij,mj->mi", R_wc, J0 + tc) + C - J0
    return PersonTrack(
        track_id=int(track_id), frames=frames,
        global_orient_world=go_world, global_orient_cam=Rc[:, 0].copy(), body_pose=Rc[:, 1:].copy(),
        betas=np.zeros((M, 10)) if betas is None else np.asarray(betas, dtype=np.float64),
        transl_world=transl_world, transl_cam=tc.copy(), joints_world=joints_world, joints_cam=joints_cam,
        confidence=np.ones(M) if confidence is None else np.asarray(confidence, dtype=np.float64),
        contacts=np.zeros((M, 2), bool) if contacts is None else np.asarray(contacts, dtype=bool),
        rest_joints=J.copy(), body_model=body_model, name=name,
    )


def floor_height_from_feet(people: list[PersonTrack], percentile: float = 5.0) -> float | None:
    """Floor height: a low percentile of each frame's lowest foot joint, minus the sole offset.

    A percentile rather than the minimum, so one bad frame (a foot through the floor) does not
    lift everyone else into the air.
    """
    lows = [p.joints_world[:, list(LEFT_FOOT_JOINTS + RIGHT_FOOT_JOINTS), 2].min(axis=1)
            for p in people if len(p.frames)]
    if not lows:
        return None
    return float(np.percentile(np.concatenate(lows), percentile)) - SOLE_BELOW_FOOT_JOINTS_M


def shift_result_vertically(result: Result, dz: float) -> None:
    """Move the whole world (camera and people) by dz along +Z, in place."""
    offset = np.array([0.0, 0.0, dz])
    result.camera.t = np.asarray(result.camera.t, dtype=np.float64) + offset
    for p in result.people:
        p.joints_world = np.asarray(p.joints_world, dtype=np.float64) + offset
        p.transl_world = np.asarray(p.transl_world, dtype=np.float64) + offset


def scale_person_about_camera(person: PersonTrack, centres: np.ndarray, factor: float) -> None:
    """In place: the person `factor` times as large and as far from each frame's camera centre
    (centres (M,3)), which leaves every joint on its camera ray."""
    C = np.asarray(centres, dtype=np.float64)
    person.joints_world = C[:, None] + factor * (np.asarray(person.joints_world, dtype=np.float64) - C[:, None])
    person.transl_world = C + factor * (np.asarray(person.transl_world, dtype=np.float64) - C)
    person.joints_cam = factor * np.asarray(person.joints_cam, dtype=np.float64)
    person.transl_cam = factor * np.asarray(person.transl_cam, dtype=np.float64)
    person.rest_joints = factor * np.asarray(person.rest_joints, dtype=np.float64)
