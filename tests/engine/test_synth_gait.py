"""The procedural walk (the demo's motion, no shared data): planted feet stay put, no foot goes
through the floor, and it travels at its speed once written as AMASS keys and read back."""

import numpy as np
import pytest

from tram_engine.skeleton import ABOVE_SOLE, forward_kinematics, template_rest_joints
from tram_engine.synth import gait
from tram_engine.synth.motion import load_amass


def _joints(rotations, trans):
    return forward_kinematics(template_rest_joints(), rotations, trans)[0]


def test_planted_ankles_stay_put_and_soles_stay_above_the_floor():
    R, t = gait.walk(4.4)
    J = _joints(R, t)
    soles = np.minimum.reduce([J[:, j, 2] - h for j, h in ABOVE_SOLE.items()])
    assert soles.min() > -1e-3                             # no foot through the floor
    for ankle in (7, 8):
        step = np.linalg.norm(np.diff(J[:, ankle], axis=0), axis=1)
        planted = step < 1e-4                              # under 0.012 m/s
        assert 0.45 < planted.mean() < 0.55                # planted for half of each cycle
        assert np.abs(J[1:][planted, ankle, 2] - gait.ANKLE_HEIGHT_M).max() < 1e-3
    assert (J[-1, 0, 0] - J[0, 0, 0]) / 4.4 == pytest.approx(gait.SPEED_MPS, rel=0.01)


def test_written_walk_reads_back_as_the_same_motion(tmp_path):
    path = gait.write_walk(tmp_path / "walk.npz", seconds=2.2)
    clip = load_amass(path)
    R, t = gait.walk(2.2)
    assert clip.fps == gait.FPS and len(clip.trans) == len(t)
    assert np.abs(_joints(clip.rotations, clip.trans) - _joints(R, t)).max() < 1e-6
