"""`frames="tram"`: every frame as TRAM's demo sees it, written to JPEG by OpenCV (quality 95, its
default) and read back."""

import cv2
import numpy as np
import pytest

from tram_engine.video import open_frames


def _clip(tmp_path, n=4):
    rng = np.random.default_rng(0)
    frames = []
    for k in range(n):
        img = np.zeros((48, 64, 3), np.uint8)
        img[:] = rng.integers(0, 255, 3)
        img[8 + k:30 + k, 10:40] = (250, 30, 90)                    # sharp edges: JPEG visibly changes them
        img[30:, :] = rng.integers(0, 255, (18, 64, 3))
        frames.append(img)
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 25.0, (64, 48))
    if not writer.isOpened():
        pytest.skip("OpenCV here cannot write a lossless AVI")
    for img in frames:
        writer.write(img)
    writer.release()
    return path


def test_tram_frames_are_the_official_jpeg_round_trip(tmp_path):
    path = _clip(tmp_path)
    decoded = list(open_frames(path).frames())
    tram = list(open_frames(path, mode="tram").frames(1, 3))
    assert [i for i, _ in tram] == [1, 2]
    for i, img in tram:
        jpg = tmp_path / f"{i:04d}.jpg"
        cv2.imwrite(str(jpg), decoded[i][1])                       # TRAM: imwrite with the defaults
        np.testing.assert_array_equal(img, cv2.imread(str(jpg)))
        explicit = cv2.imdecode(cv2.imencode(".jpg", decoded[i][1], [cv2.IMWRITE_JPEG_QUALITY, 95])[1], 1)
        np.testing.assert_array_equal(img, explicit)
        assert np.abs(img.astype(int) - decoded[i][1]).mean() > 0.1   # the round trip is not a no-op


def test_a_folder_source_round_trips_too_and_a_bad_mode_is_named(tmp_path):
    folder = tmp_path / "frames"
    folder.mkdir()
    img = np.random.default_rng(1).integers(0, 255, (20, 30, 3)).astype(np.uint8)
    cv2.imwrite(str(folder / "0000.png"), img)
    (_, out), = open_frames(folder, mode="tram").frames()
    np.testing.assert_array_equal(out, cv2.imdecode(cv2.imencode(".jpg", img)[1], cv2.IMREAD_COLOR))
    (_, plain), = open_frames(folder).frames()
    np.testing.assert_array_equal(plain, img)
    with pytest.raises(ValueError, match="decoded, tram"):
        open_frames(folder, mode="jpeg")


def test_reconstruct_reads_the_frames_the_way_it_is_told(tmp_path, monkeypatch):
    """`tram reconstruct --frames tram` reaches the frame source of every stage."""
    from tram_engine import cli, pipeline

    seen = []

    def fake_open(path, mode="decoded", **kwargs):
        seen.append(mode)
        raise ValueError("stop here")

    monkeypatch.setattr(pipeline, "open_frames", fake_open)
    video = tmp_path / "clip.mp4"
    video.write_bytes(b"")
    assert cli.main(["reconstruct", str(video), "-o", str(tmp_path / "out.npz"), "--frames", "tram",
                     "--progress", "none"]) == 2
    assert cli.main(["reconstruct", str(video), "-o", str(tmp_path / "out.npz"), "--progress", "none"]) == 2
    assert seen == ["tram", "decoded"]
