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
    out = smooth_depth_along_rays(truth, centres, np.arange(len(truth)))
    assert np.abs(out - truth).max() < 1e-6


def test_depth_jitter_is_taken_out_along_the_rays_and_the_camera_surge_is_not_put_into_the_person(rng):
    truth, centres = _walk_past_a_surging_camera()
    n = len(truth)
    rays = (truth - centres) / np.linalg.norm(truth - centres, axis=1, keepdims=True)
    measured = truth + (0.04 * rng.normal(size=n))[:, None] * rays       # 4 cm of depth noise a frame
    frames = np.arange(n)
    out = smooth_depth_along_rays(measured, centres, frames)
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
    out = smooth_depth_along_rays(measured, centres, frames)
    assert np.array_equal(out[30:32], measured[30:32])
    # A jump between runs is not spread into either run.
    measured[32:] += (measured[32:] - centres[32:]) * 0.5
    out = smooth_depth_along_rays(measured, centres, frames)
    assert np.abs(out[:30] - truth[:30]).max() < 1e-6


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
