"""Steps, cadence and the slow-motion check (tram_engine.metrics.plausibility.gait), on the procedural
walk: 1.2 m/s, two steps in 1.1 s (109 steps a minute, 0.66 m each)."""

from types import SimpleNamespace

import numpy as np
import pytest

from tram_engine.metrics.plausibility import LIMITS, gait, judge, slow_motion_warning
from tram_engine.skeleton import forward_kinematics, template_rest_joints
from tram_engine.synth import gait as walk_motion


def _walker(seconds: float, every: int = 1):
    """The walk at 120 / every samples per second, as the fields gait() reads."""
    R, t = walk_motion.walk(seconds)
    R, t = R[::every], t[::every]
    joints = forward_kinematics(template_rest_joints(), R, t)[0]
    return SimpleNamespace(joints_world=joints, global_orient_world=R[:, 0], frames=np.arange(len(t)),
                           name="person_1")


def test_a_real_time_walk_has_a_walkers_cadence_and_no_warning():
    person = _walker(6.0, every=4)                     # 30 fps
    g = gait(person, 30.0)
    assert g["cadence_spm"] == pytest.approx(60 * 2 / walk_motion.CYCLE_S, rel=0.05)
    assert g["step_length_m"] == pytest.approx(walk_motion.SPEED_MPS * walk_motion.CYCLE_S / 2, rel=0.05)
    assert g["steps"] >= 9
    assert slow_motion_warning(person, 30.0) is None


def test_the_same_walk_played_three_times_slower_is_called_slow_motion():
    person = _walker(6.0, every=1)                     # filmed at 120, played at 40 fps: 3x slow
    g = gait(person, 40.0)
    assert g["cadence_spm"] == pytest.approx(60 * 2 / walk_motion.CYCLE_S / 3, rel=0.05)
    warning = slow_motion_warning(person, 40.0)
    assert warning.startswith("36 steps a minute of 0.66 m") and "--capture-fps" in warning
    # The rate it suggests: the walk's 36 steps a minute at 40 fps would be 110 at 121 fps (filmed at 120).
    assert "about 121 if this is a walk at 110 steps a minute" in warning
    # Given the rate it was filmed at, the clock is right again; given too low a rate, it says so.
    assert slow_motion_warning(person, 120.0, capture_given=True) is None
    assert "still slow motion at the --capture-fps given (60)" in slow_motion_warning(person, 60.0, capture_given=True)


def test_short_steps_or_too_few_are_not_judged():
    person = _walker(6.0, every=1)
    person.joints_world = person.joints_world.copy()
    person.joints_world[:, 0, :2] *= 0.5               # the pelvis covers half the ground: 0.33 m steps
    assert gait(person, 40.0)["step_length_m"] < LIMITS.stride_step_m
    assert slow_motion_warning(person, 40.0) is None   # a shuffle, as a tennis player's or a boxer's
    assert gait(_walker(1.0, every=4), 30.0) == {}     # under two steps


def test_the_judge_names_the_check_and_counts_the_warning():
    numbers = {"camera": {"motion": "static", "registered": 1.0, "fx_over_fy": 1.0, "height_m": 1.5},
               "people": [{"id": 1, "name": "person_1", "height_m": 1.7, "cadence_spm": 36.0,
                           "step_length_m": 0.66}], "warnings": []}
    (finding,) = judge(numbers).findings
    assert finding.check == "cadence" and not finding.warned
    numbers["warnings"] = ["person_1: 36 steps a minute of 0.66 m: ... probably slow motion ..."]
    assert judge(numbers).findings[0].warned
    numbers["people"][0]["step_length_m"] = 0.3
    assert judge(numbers).ok
