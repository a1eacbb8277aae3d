"""Which way is up: the gravity under which the people's planted feet lie on one floor.

Each cue for gravity fails somewhere on real footage: the scene's largest plane can be a wall or a
slope (a runner came out leaning 30 degrees), a plane fitted to the feet of two people standing
apart leaves its tilt about the line between them free, the camera is not always held level, and
a monocular body's lean towards the camera is uncertain by 5-15 degrees. What holds for the right
one: every planted foot of every person, at any place on the floor, is at the same height, and the
camera is at a height a person can hold it. So each cue proposes an up, and the one whose floor
the planted feet agree on best is kept; a cue earlier in the list wins unless a later one is
clearly better.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..conventions import in_picture
from .contacts import CONTACT_SPEED_MPS, SIDES, foot_speeds, lowest_soles
from .people_scale import FOOT_JOINTS

ON_FLOOR_M = 0.10            # a planted sole this close to the floor is on it
MIN_PLANTED = 10             # fewer planted frames than this cannot judge a floor
CLEARLY_BETTER = 0.10        # share of planted feet a later cue must add to win
CAMERA_HEIGHT_M = (0.2, 4.0)  # outside this, a cue's floor is not one a camera films from
MIN_CAMERA_ABOVE_FEET_M = 0.5  # a camera nearer the feet than this cannot tell their distance by the floor
MIN_SHORT_CLIP_SOLES = 3
OTHERS_AGREE = 0.8             # share of the other people's planted soles on the floor they give


@dataclass
class FloorFit:
    name: str
    up: np.ndarray
    on_floor: float          # share of planted soles within ON_FLOOR_M of the floor
    camera_height: float     # above that floor
    planted: int


def feet_in_view(joints_cam: np.ndarray, intrinsics, width: int, height: int, margin: float = 0.02) -> np.ndarray:
    """(M,) bool: every foot joint of the frame projects inside the picture. A foot the camera did not
    see (cut off by the frame's edge) was placed by the pose model's guess, and does not vote for
    the floor."""
    return in_picture(joints_cam[:, list(FOOT_JOINTS)], intrinsics, width, height, margin).all(axis=1)


def planted_rows(joints_world: np.ndarray, frames: np.ndarray, fps: float, seen: np.ndarray | None = None):
    """The frames where the lowest foot is slow (and, given `seen`, in view): (their rows (K,), the
    foot joint positions (K,3), their sole offsets (K,))."""
    joint, position, offset = lowest_soles(joints_world)
    speeds = foot_speeds(joints_world, frames, fps)        # (M,2): left (ankle, toe), right
    side = np.isin(joint, SIDES[1]).astype(int)
    slow = speeds[np.arange(len(joint)), side] < CONTACT_SPEED_MPS
    rows = np.flatnonzero(slow if seen is None else slow & seen)
    return rows, position[rows], offset[rows]


def fit_floor_along(name: str, up: np.ndarray, soles: np.ndarray, offsets: np.ndarray,
                    camera_centres: np.ndarray) -> FloorFit:
    up = up / np.linalg.norm(up)
    heights = soles @ up - offsets
    floor = float(np.median(heights))
    return FloorFit(name, up, float(np.mean(np.abs(heights - floor) <= ON_FLOOR_M)),
                    float(np.median(camera_centres @ up)) - floor, len(heights))


def _every_lowest_sole(joints_world: np.ndarray, seen: np.ndarray | None = None):
    """Every frame's (in view, given `seen`) lowest foot joint: (rows, positions, sole offsets)."""
    rows = np.arange(len(joints_world)) if seen is None else np.flatnonzero(seen)
    _, position, offset = lowest_soles(joints_world[rows])
    return rows, position, offset


def _short_clip(people_joints) -> bool:
    return bool(people_joints) and max(len(person[1]) for person in people_joints) < MIN_PLANTED


def _soles_per_person(people_joints, fps: float) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """people_joints: (joints_world, frames) or (joints_world, frames, seen) per person. Each one's
    planted soles (rows, foot joint positions, sole offsets); in a clip too short to see a foot stay
    (every person in fewer than MIN_PLANTED frames), the lowest sole of every frame: people stand
    and walk on the floor."""
    if _short_clip(people_joints):
        return [_every_lowest_sole(person[0], *person[2:]) for person in people_joints]
    none = (np.zeros(0, int), np.zeros((0, 3)), np.zeros(0))
    return [planted_rows(*person[:2], fps, *person[2:]) if len(person[1]) > 1 else none for person in people_joints]


def _pooled_soles(people_joints, fps: float):
    """The planted soles of all (_soles_per_person), pooled: (positions, sole offsets)."""
    picked = _soles_per_person(people_joints, fps)
    if not picked:
        return np.zeros((0, 3)), np.zeros(0)
    return np.concatenate([p[1] for p in picked]), np.concatenate([p[2] for p in picked])


def scales_onto_floor(people_joints: list[tuple], centres: list[np.ndarray], fps: float) -> list[float | None]:
    """Per person, the factor about the camera centre that puts their planted soles on the floor that
    at least two other people stand on, where those agree on it (None otherwise, or where the camera
    is too close above the feet to tell). A monocular body's size comes from an adult's height, and
    its distance with it: a shorter person comes out smaller and nearer, their feet above the floor
    the others stand on. Scaling about the camera moves distance and size together, so the picture
    stays the same. With two people it is not known whose size is wrong, and neither moves.
    people_joints as for _soles_per_person; centres: per person, the camera centres of their frames."""
    least = MIN_SHORT_CLIP_SOLES if _short_clip(people_joints) else MIN_PLANTED
    soles = _soles_per_person(people_joints, fps)
    heights = [position[:, 2] - offset for _, position, offset in soles]
    out = []
    for k, ((rows, position, offset), C) in enumerate(zip(soles, centres)):
        others = [h for j, h in enumerate(heights) if j != k and len(h) >= least]
        if len(others) < 2:
            out.append(None)
            continue
        pooled = np.concatenate(others)
        floor = float(np.median(pooled))
        above = C[rows, 2] - position[:, 2]
        usable = above > MIN_CAMERA_ABOVE_FEET_M
        if np.mean(np.abs(pooled - floor) <= ON_FLOOR_M) < OTHERS_AGREE or usable.sum() < least:
            out.append(None)
            continue
        # c + s (z - c) = floor + offset: the sole comes down (or up) to the others' floor.
        out.append(float(np.median((C[rows, 2][usable] - floor - offset[usable]) / above[usable])))
    return out


def floor_of_planted_feet(people_joints: list[tuple], fps: float) -> float | None:
    """The floor's height (z): the median planted sole of all people, or None with too few."""
    soles, offsets = _pooled_soles(people_joints, fps)
    if len(soles) < MIN_PLANTED:
        return None
    return float(np.median(soles[:, 2] - offsets))


def choose_up(candidates: list[tuple[str, np.ndarray]], people_joints: list[tuple],
              camera_centres: np.ndarray, fps: float) -> tuple[FloorFit | None, list[FloorFit]]:
    """candidates: (name, up) in order of preference; people_joints: (joints_world, frames) or
    (joints_world, frames, feet seen) per person. Returns the chosen fit (None when too few feet
    are planted to judge) and every fit. When no cue puts the camera at a possible height, all
    compete (the camera-height check then says so)."""
    soles, offsets = _pooled_soles(people_joints, fps)
    if len(soles) < MIN_PLANTED:
        return None, []
    fits = [fit_floor_along(name, up, soles, offsets, camera_centres) for name, up in candidates]
    lo, hi = CAMERA_HEIGHT_M
    possible = [f for f in fits if lo <= f.camera_height <= hi] or fits
    best = possible[0]
    for fit in possible[1:]:
        if fit.on_floor > best.on_floor + CLEARLY_BETTER:
            best = fit
    return best, fits
