"""Fisheye footage: the equidistant model, undistorted frames, and the focal measured from straight edges."""

from dataclasses import replace
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from tram_engine.pipeline import ReconstructOptions, _fisheye_lens
from tram_engine.video import open_frames
from tram_engine.video.fisheye import FisheyeLens, lens_of, measure_fisheye, write_pinhole_video

W, H = 640, 360


def _lines_picture(seed: int = 0, size: tuple = (W, H)) -> np.ndarray:
    """A pinhole picture of straight edges that do not cross: one line of random angle per 320x240 cell."""
    rng = np.random.default_rng(seed)
    w, h = size
    img = np.full((h, w, 3), 90, np.uint8)
    for cx in np.arange(160, w, 320):
        for cy in np.arange(120, h, 240):
            angle = rng.uniform(0, np.pi)
            reach = 0.45 / max(abs(np.cos(angle)) / 320, abs(np.sin(angle)) / 240)    # inside the cell
            d = reach * np.array([np.cos(angle), np.sin(angle)])
            shade = int(rng.choice([20, 220]))
            cv2.line(img, tuple(int(v) for v in (cx - d[0], cy - d[1])), tuple(int(v) for v in (cx + d[0], cy + d[1])),
                     (shade,) * 3, 3, cv2.LINE_AA)
    return img


def _through_fisheye(seed: int, focal: float) -> np.ndarray:
    """What an equidistant fisheye of `focal` px records of a scene of straight edges (the scene's pinhole
    picture, with the same focal and centre, reaches well past the fisheye's frame)."""
    wide = (3 * W, 3 * H)
    scene = _lines_picture(seed, wide)
    lens = FisheyeLens(focal, (W / 2, H / 2))
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    src = (lens.to_pinhole(np.stack([u, v], -1)) + [W, H]).astype(np.float32)
    return cv2.remap(scene, src[..., 0], src[..., 1], cv2.INTER_AREA, borderValue=(90, 90, 90))


def _pinhole_view(seed: int) -> np.ndarray:
    return _lines_picture(seed, (3 * W, 3 * H))[H:2 * H, W:2 * W]


def test_a_ray_lands_at_f_theta_and_its_pinhole_picture_at_f_tan_theta():
    lens = FisheyeLens(300.0, (320.0, 180.0))
    theta = np.radians(50)
    fisheye = np.array([320.0 + 300.0 * theta, 180.0])
    np.testing.assert_allclose(lens.to_pinhole(fisheye), [320.0 + 300.0 * np.tan(theta), 180.0])
    points = np.random.default_rng(1).uniform([0, 0], [W, H], (200, 2))
    np.testing.assert_allclose(lens.to_fisheye(lens.to_pinhole(points)), points, atol=1e-9)
    assert np.isnan(lens.to_pinhole(np.array([320.0 + 300.0 * 1.5, 180.0]))).all()   # 86 degrees off the axis


def test_the_fisheyes_focal_is_measured_from_edges_it_bends():
    frames = [_through_fisheye(seed, 300.0) for seed in range(5)]
    measured = measure_fisheye(frames)
    assert measured.fisheye_like and measured.pieces >= 30
    assert measured.focal == pytest.approx(300.0, rel=0.1)
    straight = measure_fisheye([_pinhole_view(seed) for seed in range(5)])
    assert not straight.fisheye_like and straight.ratio > 0.9


def test_frames_come_undistorted_and_the_straight_edges_back(tmp_path):
    pinhole, fisheye = _pinhole_view(4), _through_fisheye(4, 300.0)
    cv2.imwrite(str(tmp_path / "000000.png"), fisheye)
    source = open_frames(tmp_path)
    source.lens = FisheyeLens(300.0, (W / 2, H / 2))
    (_, undistorted), = list(source.frames())
    lines = np.abs(pinhole.astype(int) - 90).max(axis=2) > 60      # the straight edges' pixels

    def on_lines(img):
        return float((np.abs(img.astype(int) - 90).max(axis=2)[lines] > 30).mean())

    assert on_lines(undistorted) > 0.8 and on_lines(fisheye) < 0.4
    (_, other), = list(replace(source, lens=FisheyeLens(600.0, (W / 2, H / 2))).frames())   # its own maps
    assert on_lines(other) < 0.6


def _source(tmp_path, picture):
    for k in range(5):
        cv2.imwrite(str(tmp_path / f"{k:06d}.png"), picture(k))
    return open_frames(tmp_path)


def test_fisheye_footage_without_the_option_gets_a_warning_and_is_left_as_it_is(tmp_path):
    source = _source(tmp_path, lambda k: _through_fisheye(k, 300.0))
    lens, info, warnings = _fisheye_lens(source, 0, 5, ReconstructOptions(), None)
    assert lens is None and info["model"] == "pinhole"
    assert len(warnings) == 1 and "bend as through a fisheye lens" in warnings[0] and "--fisheye" in warnings[0]
    lens, info, warnings = _fisheye_lens(source, 0, 5, ReconstructOptions(fisheye="auto"), None)
    assert lens.focal == pytest.approx(300.0, rel=0.1) and info["focal_source"] == "plumb-line"
    assert lens.centre == (W / 2, H / 2)
    assert any("undistorted as through an equidistant fisheye" in w for w in warnings)


def test_pinhole_footage_says_nothing_and_a_given_focal_is_used(tmp_path):
    source = _source(tmp_path, _pinhole_view)
    assert _fisheye_lens(source, 0, 5, ReconstructOptions(), None) == (None, {}, [])
    lens, info, _ = _fisheye_lens(source, 0, 5, ReconstructOptions(fisheye=280.0), None)
    assert lens.focal == 280.0 and info == {"model": "fisheye-equidistant", "focal_px": 280.0, "focal_source": "user"}
    with pytest.raises(ValueError, match="--fisheye takes the fisheye's own focal"):
        _fisheye_lens(source, 0, 5, ReconstructOptions(fisheye="auto"), 500.0)
    with pytest.raises(ValueError, match="must be a positive number"):
        _fisheye_lens(source, 0, 5, ReconstructOptions(fisheye=-2.0), None)


def test_a_plain_picture_assumes_an_action_cameras_fisheye(tmp_path):
    source = _source(tmp_path, lambda k: np.full((H, W, 3), 128, np.uint8))
    lens, info, warnings = _fisheye_lens(source, 0, 5, ReconstructOptions(fisheye="auto"), None)
    assert info["focal_source"] == "assumed" and lens.focal == pytest.approx(320 / np.radians(60))
    assert any("no straight edges" in w for w in warnings)


def test_the_cli_takes_fisheye_with_or_without_its_focal(capsys):
    from tram_engine.cli import build_parser

    parser = build_parser()
    assert parser.parse_args(["reconstruct", "v.mp4", "-o", "o.npz", "--fisheye"]).fisheye == "auto"
    assert parser.parse_args(["reconstruct", "v.mp4", "-o", "o.npz", "--fisheye", "310"]).fisheye == 310.0
    assert parser.parse_args(["reconstruct", "v.mp4", "-o", "o.npz"]).fisheye is None
    with pytest.raises(SystemExit):
        parser.parse_args(["reconstruct", "v.mp4", "-o", "o.npz", "--fisheye", "wide"])
    assert "must be a positive number of pixels, or auto" in capsys.readouterr().err


def test_a_result_names_the_lens_its_frames_were_undistorted_for():
    source = SimpleNamespace(width=W, height=H)
    lens = lens_of(SimpleNamespace(extra={"lens": {"model": "fisheye-equidistant", "focal_px": 301.5}}, source=source))
    assert lens == FisheyeLens(301.5, (W / 2, H / 2))
    assert lens_of(SimpleNamespace(extra={"lens": {"model": "pinhole"}}, source=source)) is None
    assert lens_of(SimpleNamespace(extra={}, source=source)) is None


def test_the_undistorted_range_is_written_as_a_video(tmp_path):
    frames = tmp_path / "frames"
    frames.mkdir()
    source = _source(frames, lambda k: _through_fisheye(k, 300.0))
    source = replace(source, fps=25.0, lens=FisheyeLens(300.0, (W / 2, H / 2)))
    path = tmp_path / "shot.undistorted.mp4"
    write_pinhole_video(source, 1, 4, path)
    written = open_frames(path)
    assert (written.frame_count, written.width, written.height, written.fps) == (3, W, H, 25.0)
    (_, first), = list(written.frames(0, 1))
    (_, expected), = list(source.frames(1, 2))
    assert np.abs(first.astype(int) - expected).mean() < 3        # MPEG-4's loss only
    assert not list(tmp_path.glob("*.partial*"))


def test_frames_past_what_the_video_holds_are_left_out_of_the_measure(tmp_path):
    from tram_engine.video.fisheye import sample_frames

    source = _source(tmp_path, lambda k: _through_fisheye(k, 300.0))
    source.frame_count = 8                      # three more than there are, as a container may claim
    source.files = source.files + [tmp_path / "missing.png"] * 3
    assert len(sample_frames(source, 0, 8)) == 3       # of frames 0, 2, 4, 5 and 7, the first three exist
    assert measure_fisheye([]).focal is None
