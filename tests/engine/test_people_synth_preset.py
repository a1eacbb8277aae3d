"""The crossing preset: people whose paths cross in front of a static camera, one passing in front."""

import numpy as np

from conftest import shared_data
from tram_engine.synth.motion import CLIPS, motion_file
from tram_engine.synth.plan import build_plan
from tram_engine.synth.settings import SynthSettings


def test_crossing_preset_people_cross_and_one_passes_in_front():
    s = SynthSettings(seed=0, preset="crossing", num_people=3)
    assert s.frames == 120
    shared_data(*CLIPS[s.motion])          # the mocap clip is shared data, as for the rendered scenes
    plan = build_plan(s, motion_file(s.motion))
    assert np.ptp(plan.cam_T, axis=0).max() == 0                     # a static camera
    uvz = []
    for person in plan.people:
        X = np.einsum("fji,fkj->fki", plan.cam_R, person.joints - plan.cam_T[:, None])   # world -> camera
        uv = np.einsum("ij,fkj->fki", plan.K, X / X[..., 2:])[..., :2]
        inside = (uv[..., 0] >= 0) & (uv[..., 0] < s.width) & (uv[..., 1] >= 0) & (uv[..., 1] < s.height)
        assert inside.mean() > 0.9
        uvz.append((uv[:, 0, 0], X[:, 0, 2]))
    (u0, z0), (u1, z1), (u2, _) = uvz
    # Persons 0 and 1 swap sides in the picture (they cross) on lanes about a metre apart in depth.
    assert np.sign(u0[0] - u1[0]) != np.sign(u0[-1] - u1[-1])
    assert 0.6 < abs(np.median(z0 - z1)) < 1.4
    # Person 2 cuts across: in the middle of the picture while the others cross.
    mid = s.frames // 2
    assert abs(u2[mid] - s.width / 2) < 0.25 * s.width


def _in_view(plan, s, person):
    """(F,J) bool: each joint in front of the camera and inside the picture."""
    X = np.einsum("fji,fkj->fki", plan.cam_R, person.joints - plan.cam_T[:, None])
    uv = np.einsum("ij,fkj->fki", plan.K, X / X[..., 2:])[..., :2]
    return (X[..., 2] > 0) & (uv[..., 0] >= 0) & (uv[..., 0] < s.width) & (uv[..., 1] >= 0) & (uv[..., 1] < s.height)


def test_leave_return_preset_person_walks_out_of_the_picture_and_back():
    s = SynthSettings(seed=0, preset="leave-return", num_people=3, motion="procedural-walk")
    assert s.frames == 300
    plan = build_plan(s, motion_file(s.motion))
    assert np.ptp(plan.cam_T, axis=0).max() == 0                     # a static camera
    person, others = plan.people[0], plan.people[1:]
    seen = _in_view(plan, s, person)
    edge = s.frames // 5
    assert seen[:edge].all() and seen[-edge:].all()                  # the whole body at the start and the end
    gone = np.flatnonzero(~seen.any(axis=1))
    assert len(gone) >= 60 and np.all(np.diff(gone) == 1)            # away for 2 s or more, once
    assert np.any([_in_view(plan, s, p)[gone].all(axis=1).mean() > 0.5 for p in others])   # someone else in view
    # He walks out and back on one line, without a jump where he turns.
    root = person.joints[:, 0]
    assert np.linalg.norm(np.diff(root, axis=0), axis=1).max() < 0.1
    assert np.linalg.norm(root[-1, :2] - root[0, :2]) < 0.5
