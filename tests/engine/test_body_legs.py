"""Leg labels the pose model swapped for a few frames, found by the smoothness of the legs' paths."""

import numpy as np

from tram_engine.body.legs import LEFT_LEG, RIGHT_LEG, swap_legs, untangled_legs


def _walker_landmarks(n=60, fps=30.0):
    """33 BlazePose landmarks in pixels: a body 300 px tall walking right at 60 px/s, its legs
    swinging in opposite phase at one stride a second; visibility 0.9."""
    t = np.arange(n) / fps
    lm = np.zeros((n, 33, 3))
    hips_x = 200 + 60 * t
    lm[:, :, 0] = hips_x[:, None]
    lm[:, :, 1] = 100.0                       # everything above the hips, high up
    lm[:, :, 2] = 0.9
    for side, (knee, ankle, heel, toe) in ((1, LEFT_LEG), (-1, RIGHT_LEG)):
        swing = side * 40 * np.sin(2 * np.pi * t)
        for joint, depth in ((knee, 0.5), (ankle, 1.0), (heel, 1.05), (toe, 1.1)):
            lm[:, joint, 0] = hips_x + depth * swing
            lm[:, joint, 1] = 250 + 150 * depth
    return lm


def test_a_run_of_swapped_legs_is_found_and_put_back():
    clean = _walker_landmarks()
    seen = clean.copy()
    swapped = np.zeros(len(seen), bool)
    swapped[20:27] = True                      # the detector swapped the legs for 7 frames
    seen = swap_legs(seen, swapped)
    assert not np.allclose(seen, clean)
    found = untangled_legs(seen, np.arange(len(seen)))
    assert np.flatnonzero(found).tolist() == list(range(20, 27))
    np.testing.assert_array_equal(swap_legs(seen, found), clean)


def test_clean_legs_and_short_runs_are_left_as_detected():
    clean = _walker_landmarks()
    assert not untangled_legs(clean, np.arange(len(clean))).any()
    # two runs of frames (a gap at 30-34): each is judged on its own, and a run of two is too short
    frames = np.r_[np.arange(30), np.arange(35, 60)]
    assert not untangled_legs(clean[frames], frames).any()
    two = swap_legs(clean[:2], np.array([True, False]))
    assert not untangled_legs(two, np.arange(2)).any()


def test_swap_exchanges_only_the_legs():
    lm = np.random.default_rng(0).uniform(0, 100, (3, 33, 3))
    out = swap_legs(lm, np.array([False, True, False]))
    np.testing.assert_array_equal(out[[0, 2]], lm[[0, 2]])
    np.testing.assert_array_equal(out[1, list(LEFT_LEG)], lm[1, list(RIGHT_LEG)])
    np.testing.assert_array_equal(out[1, list(RIGHT_LEG)], lm[1, list(LEFT_LEG)])
    others = [k for k in range(33) if k not in LEFT_LEG + RIGHT_LEG]
    np.testing.assert_array_equal(out[1, others], lm[1, others])
