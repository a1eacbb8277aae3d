"""The bad-input catalogue: a user's files, not the project's renders. Each case gets a clear error
naming the file and what is wrong, or the right result, and loses nothing (README: Bad input).
Small made-up files only."""

from __future__ import annotations

import errno
import json
import struct
from pathlib import Path

import cv2
import numpy as np
import pytest

from helpers.synthetic import random_result, synthetic_smpl_arrays, write_smpl_pkl
from tram_engine.camera.inputs import load_masks, parse_intrinsics, read_depth, read_mask
from tram_engine.contract import ResultFileError, load_result, save_result
from tram_engine.video import VideoError, open_frames, probe_video

W, H = 64, 48


def _write_video(path: Path, frames: int = 10, size=(W, H), fourcc: str = "mp4v") -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 25.0, size)
    for i in range(frames):
        img = np.zeros((size[1], size[0], 3), np.uint8)
        img[:10, :20] = 255                 # a white block top-left: shows which way up a frame is
        img[-5:, -5:] = (0, 0, 8 * i)
        writer.write(img)
    writer.release()
    return path


def _person(value=255, dtype=np.uint8, size=(W, H)) -> np.ndarray:
    """A person-shaped block (value) on background 0."""
    m = np.zeros((size[1], size[0]), dtype)
    m[10:40, 20:36] = value
    return m


PERSON = (_person(1) > 0).astype(np.uint8)


# --- video ------------------------------------------------------------------------------------

def test_missing_video(tmp_path):
    with pytest.raises(VideoError, match=r"nope\.mp4: video file not found"):
        open_frames(tmp_path / "nope.mp4")


def test_corrupt_video(tmp_path):
    bad = tmp_path / "noise.mp4"
    bad.write_bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    with pytest.raises(VideoError, match=r"noise\.mp4: cannot be opened as a video"):
        open_frames(bad)


def test_truncated_video(tmp_path):
    whole = _write_video(tmp_path / "whole.mp4")
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(whole.read_bytes()[: whole.stat().st_size // 2])    # the index (moov) is at the end
    with pytest.raises(VideoError, match=r"cut\.mp4: cannot be opened"):
        open_frames(cut)


def test_video_with_zero_frames(tmp_path):
    empty = _write_video(tmp_path / "empty.avi", frames=0, fourcc="MJPG")
    with pytest.raises(VideoError, match=r"empty\.avi: (the video has no frames|cannot be opened)"):
        open_frames(empty)


def test_odd_frame_sizes_keep_every_pixel(tmp_path):
    """A size no codec block divides (70x42: not a multiple of 8 or 16) from a video; odd sizes from
    a frame folder (OpenCV's video writer rounds odd sizes down to even, so no odd video is made here)."""
    video = _write_video(tmp_path / "odd.mp4", size=(70, 42))
    source = open_frames(video)
    frames = list(source.frames())
    assert (source.width, source.height) == (70, 42) and len(frames) == 10
    assert all(img.shape == (42, 70, 3) for _, img in frames)
    folder = _frames_folder(tmp_path / "odd", [0, 1], sizes=[(65, 49), (65, 49)])
    assert [img.shape for _, img in open_frames(folder).frames()] == [(49, 65, 3)] * 2


def _set_rotation(path: Path, degrees_cw: int) -> None:
    """Write a display matrix into the MP4's track header, as a phone does for portrait video."""
    data = bytearray(path.read_bytes())
    tkhd = data.index(b"tkhd")
    assert data[tkhd + 4] == 0                    # version 0 header: fixed offsets
    matrix = tkhd + 4 + 4 * 6 + 8 + 8              # version/flags, 2 times, id, reserved, duration; reserved, layer..
    a, b = {90: (0, 1), 180: (-1, 0), 270: (0, -1)}[degrees_cw]
    data[matrix:matrix + 36] = struct.pack(">9i", a << 16, b << 16, 0, -b << 16, a << 16, 0, 0, 0, 1 << 30)
    path.write_bytes(bytes(data))


def test_rotated_phone_video_comes_upright(tmp_path):
    video = _write_video(tmp_path / "phone.mp4")
    plain = next(open_frames(video).frames())[1]
    _set_rotation(video, 90)
    info = probe_video(video)
    assert (info.width, info.height, info.rotation) == (H, W, 90)      # the upright size
    source = open_frames(video)
    img = next(source.frames())[1]
    assert img.shape == (W, H, 3) and (source.width, source.height) == (H, W)
    np.testing.assert_array_equal(img, cv2.rotate(plain, cv2.ROTATE_90_CLOCKWISE))


# --- frame folders ----------------------------------------------------------------------------

def _frames_folder(folder: Path, numbers, sizes=None) -> Path:
    folder.mkdir()
    for k, n in enumerate(numbers):
        w, h = sizes[k] if sizes else (W, H)
        img = np.full((h, w, 3), 10 * k, np.uint8)
        cv2.imwrite(str(folder / f"frame_{n:04d}.png"), img)
    return folder


def test_gaps_in_frame_numbering_warn_and_masks_still_match_by_name(tmp_path):
    frames = _frames_folder(tmp_path / "frames", [1, 2, 3, 7, 8])
    source = open_frames(frames)
    assert source.frame_count == 5
    assert len(source.warnings) == 1 and "skips (3 to 7" in source.warnings[0] and str(frames) in source.warnings[0]
    masks = tmp_path / "masks"
    masks.mkdir()
    for n in (1, 2, 3, 7, 8):
        m = np.zeros((H, W), np.uint8)
        m[: n * 4] = 255                    # a mask that says which frame it belongs to
        cv2.imwrite(str(masks / f"frame_{n:04d}.png"), m)
    got = load_masks(masks, source.names, range(5), (W, H)).masks
    assert [int(m[:, 0].sum()) for m in got] == [4, 8, 12, 28, 32]   # frame_0007's mask on the 4th frame


def test_evenly_stepped_numbering_is_not_a_gap(tmp_path):
    assert open_frames(_frames_folder(tmp_path / "f", [0, 5, 10, 15])).warnings == []


def test_mixed_frame_sizes_name_the_odd_file(tmp_path):
    frames = _frames_folder(tmp_path / "frames", [0, 1, 2], sizes=[(W, H), (W, H), (W + 2, H)])
    with pytest.raises(VideoError, match=r"frame_0002\.png: the frame is 66x48, the folder's first frame 64x48"):
        list(open_frames(frames).frames())


def test_unreadable_and_empty_frame_folders(tmp_path):
    frames = _frames_folder(tmp_path / "frames", [0, 1])
    (frames / "frame_0001.png").write_text("not an image")
    with pytest.raises(VideoError, match=r"frame_0001\.png: cannot be read as an image"):
        list(open_frames(frames).frames())
    (tmp_path / "none").mkdir()
    with pytest.raises(VideoError, match=r"none: no image frames found"):
        open_frames(tmp_path / "none")


# --- masks: person is white (non-zero) on black --------------------------------------------------

def _rgba(alpha):
    grey = _person(255)
    return np.dstack([grey, grey, grey, alpha])


MASK_FORMATS = {
    "grey8-0-255": (".png", lambda: _person(255)),
    "grey8-0-1": (".png", lambda: _person(1)),
    "grey16": (".png", lambda: _person(65535, np.uint16)),
    "rgb": (".png", lambda: cv2.cvtColor(_person(255), cv2.COLOR_GRAY2BGR)),
    "rgba-opaque": (".png", lambda: _rgba(np.full((H, W), 255, np.uint8))),      # Blender writes these
    "rgba-cutout": (".png", lambda: np.dstack([np.zeros((H, W, 3), np.uint8), _person(255)])),
    "jpeg": (".jpg", lambda: _person(255)),
}


@pytest.mark.parametrize("kind", sorted(MASK_FORMATS))
def test_every_mask_format_reads_as_the_same_person(tmp_path, kind):
    suffix, make = MASK_FORMATS[kind]
    path = tmp_path / f"m{suffix}"
    assert cv2.imwrite(str(path), make(), [cv2.IMWRITE_JPEG_QUALITY, 60] if suffix == ".jpg" else [])
    got = read_mask(path)
    if suffix == ".jpg":     # lossy edges: ringing in the background must not read as person
        assert np.count_nonzero(got != PERSON) <= 0.01 * PERSON.size
        assert raw_background_noise(path) > 0          # the file really has noise there
    else:
        np.testing.assert_array_equal(got, PERSON)


def raw_background_noise(path: Path) -> int:
    raw = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    return int(np.count_nonzero((raw > 0) & (PERSON == 0)))


def test_palette_png_mask(tmp_path):
    from PIL import Image

    image = Image.fromarray(_person(1), mode="L").convert("P")
    image.putpalette([0, 0, 0, 200, 30, 30] + [0] * 762)      # index 1 drawn dark red, as DAVIS does
    image.save(tmp_path / "p.png")
    assert Image.open(tmp_path / "p.png").mode == "P"
    np.testing.assert_array_equal(read_mask(tmp_path / "p.png"), PERSON)


def _mask_folder(folder: Path, masks, suffix=".png") -> Path:
    folder.mkdir()
    for i, m in enumerate(masks):
        if m is not None:
            cv2.imwrite(str(folder / f"{i:06d}{suffix}"), m)
    return folder


NAMES = [f"{i:06d}" for i in range(6)]


def test_inverted_masks_are_noticed(tmp_path):
    inverted = _mask_folder(tmp_path / "inv", [255 - _person(255)] * 6)
    warnings = load_masks(inverted, NAMES, range(6), (W, H)).warnings
    assert len(warnings) == 1 and "inverted" in warnings[0] and str(inverted) in warnings[0]
    assert load_masks(_mask_folder(tmp_path / "ok", [_person(255)] * 6), NAMES, range(6), (W, H)).warnings == []


def test_some_frames_without_a_mask(tmp_path):
    folder = _mask_folder(tmp_path / "m", [_person(255), None, _person(255), None, None, _person(255)])
    got = load_masks(folder, NAMES, range(6), (W, H))
    assert [m is None for m in got.masks] == [False, True, False, True, True, False]
    assert len(got.warnings) == 1 and "3 of 6 frames have no mask (frames [1, 3, 4])" in got.warnings[0]


def test_no_mask_matches_and_a_mask_of_another_shape(tmp_path):
    folder = _mask_folder(tmp_path / "m", [_person(255)])
    with pytest.raises(ValueError, match=r"no mask image matches the frame names \(e.g. 000003\)"):
        load_masks(folder, NAMES, range(3, 6), (W, H))
    with pytest.raises(ValueError, match=r"000000\.png: the mask is 64x48, the frames are 48x64"):
        load_masks(folder, NAMES, range(1), (H, W))
    # the same shape at another size is fine (masks at half resolution)
    assert load_masks(folder, NAMES, range(1), (2 * W, 2 * H)).masks[0].shape == (H, W)


def test_rgba_masks_give_the_same_camera_as_grey_masks(tmp_path):
    """The reported bug: opaque RGBA masks read as 'person everywhere'. Through the whole camera
    stage, from the files: the same trajectory as the grey masks, bit for bit."""
    from tram_engine.camera import estimate_camera
    from tram_engine.camera.lite import LiteOptions

    rng = np.random.default_rng(3)
    world = cv2.resize(rng.integers(0, 255, (120, 240), dtype=np.uint8), (960, 480), interpolation=cv2.INTER_CUBIC)
    world = cv2.GaussianBlur(world, (0, 0), 1.0)
    frames = [cv2.cvtColor(world[100:340, 12 * i:12 * i + 320], cv2.COLOR_GRAY2BGR) for i in range(12)]
    person = np.zeros((240, 320), np.uint8)
    person[60:200, 140:190] = 255
    names = [f"{i:06d}" for i in range(12)]
    grey = _mask_folder(tmp_path / "grey", [person] * 12)
    rgba = _mask_folder(tmp_path / "rgba", [np.dstack([person] * 3 + [np.full_like(person, 255)])] * 12)
    cams = []
    for folder in (grey, rgba):
        masks = load_masks(folder, names, range(12), (320, 240)).masks
        np.testing.assert_array_equal(masks[0], person > 0)
        one_map = LiteOptions(mapper="incremental", max_features=1024)      # one map per run: fast
        cams.append(estimate_camera(frames, masks, intrinsics=[300.0, 300.0, 160.0, 120.0], lite_options=one_map))
    assert not cams[0].static and cams[0].valid.mean() > 0.9
    np.testing.assert_array_equal(cams[0].R, cams[1].R)
    np.testing.assert_array_equal(cams[0].t, cams[1].t)


# --- depth files -------------------------------------------------------------------------------

def test_depth_png_must_be_16_bit(tmp_path):
    cv2.imwrite(str(tmp_path / "d.png"), np.full((H, W), 100, np.uint8))
    with pytest.raises(ValueError, match=r"d\.png: depth PNGs must be 16-bit \(millimetres\), got uint8"):
        read_depth(tmp_path / "d.png")


def test_depth_png_millimetres_and_holes(tmp_path):
    raw = np.full((H, W), 1500, np.uint16)
    raw[0, 0], raw[0, 1] = 0, 65535
    cv2.imwrite(str(tmp_path / "d.png"), raw)
    d = read_depth(tmp_path / "d.png")
    assert d[0, 0] == 0 and d[0, 1] == 0 and d[5, 5] == pytest.approx(1.5)


@pytest.mark.parametrize("case", ["noise", "truncated", "pickled", "3d", "text"])
def test_bad_depth_npy(tmp_path, case):
    path = tmp_path / "d.npy"
    if case == "noise":
        path.write_bytes(b"\x00\x01garbage" * 10)
    elif case == "truncated":
        np.save(path, np.ones((H, W), np.float32))
        path.write_bytes(path.read_bytes()[:200])
    elif case == "pickled":
        np.save(path, np.array([{"depth": 1}], dtype=object), allow_pickle=True)
    elif case == "3d":
        np.save(path, np.ones((2, H, W), np.float32))
    else:
        np.save(path, np.array(["1.0"]))
    with pytest.raises(ValueError, match=r"d\.npy: "):
        read_depth(path)


# --- intrinsics ---------------------------------------------------------------------------------

@pytest.mark.parametrize("text, message", [
    ("500,500,320", "takes 4 comma-separated numbers"),
    ("500,abc,320,240", "takes 4 comma-separated numbers"),
    ("500,500,320,nan", "takes 4 comma-separated numbers"),
    ("0,500,320,240", "focal lengths must be positive"),
    ("500,-500,320,240", "focal lengths must be positive"),
    ("500,500,900,240", r"principal point \(900, 240\) is outside the 640x480 image"),
])
def test_bad_intrinsics_strings(text, message):
    with pytest.raises(ValueError, match=message):
        parse_intrinsics(text, (640, 480))


def test_good_intrinsics_string():
    assert parse_intrinsics(" 500, 510.5,320,240 ", (640, 480)) == [500.0, 510.5, 320.0, 240.0]


def test_cli_camera_reports_bad_intrinsics_naming_the_option(tmp_path, capsys):
    from tram_engine.cli import main

    video = _write_video(tmp_path / "v.avi", fourcc="MJPG")
    rc = main(["camera", str(video), "-o", str(tmp_path / "t.txt"), "--intrinsics", "500,500,90,20"])
    assert rc == 2 and "principal point (90, 20) is outside the 64x48 image" in capsys.readouterr().err
    assert not (tmp_path / "t.txt").exists()


# --- model files ----------------------------------------------------------------------------------

def test_model_file_that_is_not_a_checkpoint(tmp_path):
    from tram_engine.models.checkpoint import CheckpointError, read_checkpoint

    (tmp_path / "vimo_checkpoint.pth.tar").write_text("<html>404 Not Found</html>")   # a failed download
    with pytest.raises(CheckpointError, match=r"vimo_checkpoint\.pth\.tar: not a readable PyTorch checkpoint"):
        read_checkpoint(tmp_path / "vimo_checkpoint.pth.tar")


def test_truncated_model_file(tmp_path):
    import torch

    from tram_engine.models.checkpoint import CheckpointError, read_checkpoint

    path = tmp_path / "droid.pth"
    torch.save({"w": torch.zeros(1000)}, path)
    path.write_bytes(path.read_bytes()[:1500])
    with pytest.raises(CheckpointError, match=r"droid\.pth: not a readable PyTorch checkpoint"):
        read_checkpoint(path)


def test_another_models_file_is_refused_by_key(tmp_path):
    import torch

    from tram_engine.models.checkpoint import check_checkpoint

    path = tmp_path / "droid.pth"
    torch.save({"core.0.weight": torch.zeros(3), "depth_head.bias": torch.zeros(1)}, path)   # not DROID's keys
    report = check_checkpoint(path, "droid")
    assert not report.ok and report.matched == 0
    assert "depth_head.bias" in report.unexpected and len(report.missing) > 10


# --- SMPL files -----------------------------------------------------------------------------------

def test_bad_smpl_files(tmp_path):
    from tram_engine.body.smpl_model import SmplModelError, load_smpl_model

    (tmp_path / "text.pkl").write_text("not a pickle")
    with pytest.raises(SmplModelError, match=r"text\.pkl: not a readable SMPL model file"):
        load_smpl_model(tmp_path / "text.pkl")
    with pytest.raises(SmplModelError, match=r"gone\.pkl: SMPL model file not found"):
        load_smpl_model(tmp_path / "gone.pkl")
    arrays = synthetic_smpl_arrays(np.random.default_rng(0))
    good = write_smpl_pkl(tmp_path / "SMPL_NEUTRAL.pkl", arrays)
    assert load_smpl_model(good).num_betas == 10
    (tmp_path / "cut.pkl").write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(SmplModelError, match=r"cut\.pkl: not a readable SMPL model file"):
        load_smpl_model(tmp_path / "cut.pkl")
    partial = {k: v for k, v in arrays.items() if k != "J_regressor"}
    write_smpl_pkl_missing = tmp_path / "partial.npz"
    np.savez(write_smpl_pkl_missing, **{k: np.asarray(v) for k, v in partial.items() if k != "kintree_table"})
    with pytest.raises(SmplModelError, match=r"partial\.npz: not an SMPL model file, missing .*J_regressor"):
        load_smpl_model(write_smpl_pkl_missing)


# --- result files and output paths ------------------------------------------------------------------

def test_corrupt_and_wrong_version_result_files(tmp_path, rng):
    path = save_result(random_result(rng), tmp_path / "r.npz")
    (tmp_path / "noise.npz").write_bytes(b"PK\x03\x04" + bytes(200))
    with pytest.raises(ResultFileError, match=r"noise\.npz: not a readable result file"):
        load_result(tmp_path / "noise.npz")
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    header = json.loads(arrays["header"].tobytes())
    header["version"] = 99
    arrays["header"] = np.frombuffer(json.dumps(header).encode(), np.uint8)
    np.savez(tmp_path / "future.npz", **arrays)
    with pytest.raises(ResultFileError, match=r"future\.npz: .*version.*99"):
        load_result(tmp_path / "future.npz")


def test_unwritable_output_folder(tmp_path, rng):
    blocker = tmp_path / "a-file"
    blocker.write_text("x")                 # root ignores permissions; a file where a folder should be does not
    with pytest.raises(ResultFileError, match=r"a-file/shot\.npz: cannot write the result there"):
        save_result(random_result(rng), blocker / "shot.npz")


def test_disk_full_during_the_write_keeps_the_old_result(tmp_path, rng, monkeypatch):
    path = save_result(random_result(rng), tmp_path / "shot.npz")
    before = path.read_bytes()
    real_savez = np.savez

    def savez_until_full(fh, **arrays):
        fh.write(b"PK\x03\x04 the first bytes")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(np, "savez", savez_until_full)
    with pytest.raises(ResultFileError, match=r"shot\.npz: writing the result failed \(No space left on device\); "
                                              r"any earlier file there is unchanged"):
        save_result(random_result(rng), path)
    monkeypatch.setattr(np, "savez", real_savez)
    assert path.read_bytes() == before and load_result(path).take
    assert sorted(p.name for p in tmp_path.iterdir()) == ["shot.npz"]      # no partial file left behind


# --- cancel mid-stage ----------------------------------------------------------------------------------

def test_a_stage_cancelled_mid_way_is_redone_not_reused(tmp_path, monkeypatch):
    """Ctrl-C (or the add-on's Esc) while the people stage writes: its folder has no DONE marker, so
    the next run redoes that stage from scratch instead of loading half a file."""
    from tram_engine import pipeline

    video = _write_video(tmp_path / "clip.avi", fourcc="MJPG")
    calls = []

    def interrupted(frames, folder, *args, **kwargs):
        calls.append(Path(folder))
        (Path(folder) / "people.npz").write_bytes(b"half a file")
        raise KeyboardInterrupt

    monkeypatch.setattr(pipeline, "detect_people", interrupted)
    cache = tmp_path / "cache"
    for _ in range(2):
        with pytest.raises(KeyboardInterrupt):
            pipeline.reconstruct(video, tmp_path / "shot.npz", pipeline.ReconstructOptions(cache_dir=str(cache)))
    assert len(calls) == 2 and calls[0] == calls[1]          # the same stage folder, started again
    assert not (calls[1] / "DONE").exists() and not (tmp_path / "shot.npz").exists()
