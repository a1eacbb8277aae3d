"""What the user knows of the lens, as the focal length in pixels (tram_engine.camera.lens)."""

import math

import pytest

from tram_engine.camera.lens import LensError, focal_pixels


def test_nothing_given_leaves_the_focal_to_the_camera_stage():
    assert focal_pixels(1920, 1080) is None


def test_focal_fov_and_millimetres():
    assert focal_pixels(640, 360, focal=500) == 500.0
    assert focal_pixels(640, 360, fov=90) == pytest.approx(320.0)
    assert focal_pixels(1920, 1080, fov=60) == pytest.approx(960 * math.sqrt(3))
    # 35 mm equivalent: the picture's diagonal is the full frame's 43.27 mm, whatever the orientation.
    assert focal_pixels(1920, 1080, lens_mm=26) == pytest.approx(26 * 2202.9 / 43.267, rel=1e-4)
    assert focal_pixels(1080, 1920, lens_mm=26) == focal_pixels(1920, 1080, lens_mm=26)
    # A real focal with the sensor's width across the picture: 4.25 mm on 4.8 mm over 1920 pixels.
    assert focal_pixels(1920, 1080, lens_mm=4.25, sensor_width_mm=4.8) == pytest.approx(1700.0)


@pytest.mark.parametrize("kwargs, message", [
    ({"focal": 800, "fov": 60}, "give one of --focal, --fov"),
    ({"fov": 60, "lens_mm": 26}, "give one of --fov, --lens"),
    ({"sensor_width_mm": 6.0}, "--sensor-width needs --lens"),
    ({"fov": 0.5}, "--fov 0.5: the horizontal field of view must be 1-170 degrees"),
    ({"fov": 180}, "--fov 180"),
    ({"focal": -10}, "--focal -10: a focal length in pixels must be positive"),
    ({"lens_mm": 0}, "--lens 0"),
    ({"lens_mm": 26, "sensor_width_mm": 0}, "--sensor-width 0"),
])
def test_bad_lens_values_are_refused_by_name(kwargs, message):
    with pytest.raises(LensError, match=message):
        focal_pixels(1920, 1080, **kwargs)


def test_batch_forwards_the_lens_options_under_their_own_names():
    from tram_engine.cli import build_parser, forwarded_reconstruct_args

    args = build_parser().parse_args(["batch", "a.mp4", "--out", "o", "--lens", "26", "--sensor-width", "6.4",
                                      "--max-people", "3"])
    forwarded = forwarded_reconstruct_args(args)
    assert forwarded[forwarded.index("--lens") + 1] == "26.0"
    assert forwarded[forwarded.index("--sensor-width") + 1] == "6.4"
    assert forwarded[forwarded.index("--max-people") + 1] == "3"
    reparsed = build_parser().parse_args(["reconstruct", "a.mp4", "-o", "a.npz", *forwarded])
    assert (reparsed.lens_mm, reparsed.sensor_width_mm, reparsed.max_people) == (26.0, 6.4, 3)
