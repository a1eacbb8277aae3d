"""The world root's distance from the camera, smoothed along each frame's ray."""

import numpy as np
from scipy.ndimage import gaussian_filter1d

from tram_engine.world.contacts import smooth_depth_along_rays


def _walk_past_a_surging_camera(n: int = 150):
    """A person walking 1.2 m/s across the view, 4 m in front of a handheld camera whose operator's
    steps surge it 10 cm back and forth along the view at 2 Hz (world units: metres, 30 fps)."""
    t = np.arange(n) / 30.0
    truth = np.column_stack([1.2 * t - 1.5, np.full(n, 4.0), np.full(n, 0.9)])
    centres = np.column_stack([np.zeros(n), 0.10 * np.sin(2 * np.pi * 2.0 * t), np.full(n, 1.5)])
    return truth, centres


def _on_rays(points, truth, centres):
    """The largest sine of the angle between each point's direction from the camera and the truth's."""
    a = (points - centres) / np.linalg.norm(points - centres, axis=1, keepdims=True)
    b = (truth - centres) / np.linalg.norm(truth - centres, axis=1, keepdims=True)
    return float(np.linalg.norm(np.cross(a, b), axis=1).max())


def test_a_steady_walk_passes_through_unchanged():
    truth, centres = _walk_past_a_surging_camera()
    out = smooth_depth_along_rays(truth, centres, np.arange(len(truth)), 3.0)
    assert np.abs(out - truth).max() < 1e-6


def test_depth_jitter_is_taken_out_along_the_rays_and_the_camera_surge_is_not_put_into_the_person(rng):
    truth, centres = _walk_past_a_surging_camera()
    n = len(truth)
    rays = (truth - centres) / np.linalg.norm(truth - centres, axis=1, keepdims=True)
    measured = truth + (0.04 * rng.normal(size=n))[:, None] * rays       # 4 cm of depth noise a frame
    frames = np.arange(n)
    out = smooth_depth_along_rays(measured, centres, frames, 3.0)
    assert _on_rays(out, truth, centres) < 1e-9                          # still on the person in the picture
    error_before = np.linalg.norm(measured - truth, axis=1)[5:-5].mean()
    error_after = np.linalg.norm(out - truth, axis=1)[5:-5].mean()
    assert error_after < 0.4 * error_before
    # The same smoothing of the distance in the camera frame keeps the camera's surge in the person.
    distance = np.linalg.norm(measured - centres, axis=1)
    in_camera = centres + gaussian_filter1d(distance, 3.0, mode="nearest")[:, None] * rays
    surge_left = np.linalg.norm(in_camera - truth, axis=1)[5:-5].mean()
    assert error_after < 0.5 * surge_left


def test_runs_are_smoothed_apart_and_short_runs_left_alone(rng):
    truth, centres = _walk_past_a_surging_camera(60)
    frames = np.concatenate([np.arange(0, 30), np.arange(40, 42), np.arange(50, 78)])
    measured = truth.copy()
    measured[30:32] *= 1.3                      # the 2-frame run: too short to smooth, kept as measured
    out = smooth_depth_along_rays(measured, centres, frames, 3.0)
    assert np.array_equal(out[30:32], measured[30:32])
    # A jump between runs is not spread into either run.
    measured[32:] += (measured[32:] - centres[32:]) * 0.5
    out = smooth_depth_along_rays(measured, centres, frames, 3.0)
    assert np.abs(out[:30] - truth[:30]).max() < 1e-6


def _jogger(frames: np.ndarray, fps: float = 30.0, swing_m: float = 0.0, swing_hz: float = 3.0):
    """A player jogging 3 m/s across the view 13 m from a camera on a fixed centre (a broadcast pan),
    and their measured root: its distance from size in pixels swings by swing_m with the strides."""
    t = frames / fps
    truth = np.column_stack([3.0 * t - 2.0, np.full(len(t), 13.0), np.full(len(t), 0.9)])
    centres = np.tile([0.0, 0.0, 6.0], (len(t), 1))
    rays = (truth - centres) / np.linalg.norm(truth - centres, axis=1, keepdims=True)
    measured = truth + (swing_m * np.sin(2 * np.pi * swing_hz * t))[:, None] * rays
    return truth, centres, measured, rays


def test_a_short_run_that_ramps_along_the_view_is_pulled_back_across_its_gaps():
    """The rugby player bent over to pick up the ball: for the 8 frames between two short gaps his
    distance ramps 2.8 m towards the camera, and straight back after. Alone, the run is a straight
    line, which least acceleration keeps (10 m/s along the view)."""
    frames = np.concatenate([np.arange(0, 42), np.arange(50, 58), np.arange(62, 100)])
    truth, centres, measured, rays = _jogger(frames)
    ramp = (frames >= 50) & (frames < 58)
    measured[ramp] -= (0.4 * (frames[ramp] - 50))[:, None] * rays[ramp]
    error = lambda out: np.linalg.norm(out[ramp] - truth[ramp], axis=1).max()  # noqa: E731
    apart = smooth_depth_along_rays(measured, centres, frames, 6.0, 1.0)
    joined = smooth_depth_along_rays(measured, centres, frames, 6.0, 15.0)
    assert error(apart) > 2.5
    assert error(joined) < 0.5 * error(apart)
    assert _on_rays(joined, truth, centres) < 1e-9


def test_a_long_gap_is_not_bridged():
    frames = np.concatenate([np.arange(0, 30), np.arange(60, 90)])      # 1 s apart
    truth, centres, measured, rays = _jogger(frames)
    measured[30:] += 4.0 * rays[30:]                                   # re-found 4 m farther after the gap
    out = smooth_depth_along_rays(measured, centres, frames, 6.0, 15.0)
    np.testing.assert_allclose(out[:30], truth[:30], atol=1e-6)          # a steady jog, not pulled by the jump
    np.testing.assert_allclose(out[30:], smooth_depth_along_rays(measured[30:], centres[30:], frames[30:], 6.0),
                               atol=1e-9)


def test_the_world_stage_smooths_the_distance_over_a_fifth_of_a_second():
    """smooth_root_and_plant's own setting, at two frame rates: a 0.5 m swing at 1.5 Hz is taken out
    to under 0.1 m (the setting before, a 3-frame sigma at 30 frames/s, left 0.2 m of it)."""
    from tram_engine.world.contacts import smooth_root_and_plant

    for fps in (30.0, 60.0):
        frames = np.arange(int(4 * fps))
        truth, centres, measured, _ = _jogger(frames, fps, swing_m=0.5, swing_hz=1.5)
        person = _gliding_person(len(frames), 0.0, 0.0)
        person.joints_world = person.joints_world - person.joints_world[:, :1] + measured[:, None]
        person.transl_world = measured.copy()
        smooth_root_and_plant(person, fps=fps, camera_centres=centres)
        inner = slice(int(0.7 * fps), -int(0.7 * fps))
        # horizontal: the floor stage moves the root up and down
        assert np.linalg.norm((person.joints_world[inner, 0] - truth[inner])[:, :2], axis=1).max() < 0.1


def _gliding_person(n: int, speed_mps: float, sunk_m: float):
    """The template body upright (world Z up), gliding along x at speed_mps with its soles sunk_m
    under the floor: no foot is slow enough to count as planted."""
    from tram_engine.geometry import rx
    from tram_engine.skeleton import forward_kinematics, template_rest_joints
    from tram_engine.world import compose_person
    from tram_engine.world.contacts import sole_heights

    rest = template_rest_joints()
    R = np.broadcast_to(np.eye(3), (n, 24, 3, 3)).copy()
    R[:, 0] = rx(np.pi / 2)
    base, _ = forward_kinematics(rest, R[:1])
    transl = np.column_stack([speed_mps * np.arange(n) / 30.0, np.zeros(n), np.full(n, -sunk_m)])
    transl[:, 2] -= sole_heights(base).min()
    eye = np.broadcast_to(np.eye(3), (n, 3, 3))
    return compose_person(0, np.arange(n), R, transl, rest, eye, np.zeros((n, 3)))


def test_a_foot_under_the_floor_is_lifted_however_fast_it_moves():
    from tram_engine.world.contacts import smooth_root_and_plant, sole_heights

    person = _gliding_person(60, 1.5, 0.06)
    assert not person.contacts.any()
    smooth_root_and_plant(person, fps=30.0)
    lower = sole_heights(person.joints_world).min(axis=1)
    assert np.abs(lower[5:-5]).max() < 0.01
    assert not person.contacts.any()                # lifted, and still not planted: it moves at 1.5 m/s
