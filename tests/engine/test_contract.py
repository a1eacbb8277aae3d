import json
import zipfile

import numpy as np
import pytest

from helpers.synthetic import random_result
from tram_engine.contract import FORMAT_VERSION, ResultFileError, format_summary, load_result, save_result, summarize
from tram_engine.skeleton import forward_kinematics


def _arrays(path):
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def _rewrite(path, arrays):
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


def test_round_trip_is_exact_to_1e6(tmp_path, rng):
    result = random_result(rng)
    path = save_result(result, tmp_path / "shot.npz")
    back = load_result(path)
    assert back.source == result.source
    assert back.take == "take" and back.backends == result.backends and back.warnings == ["a warning"]
    assert back.settings == {"height": 1.75}
    for name in ("intrinsics", "R", "t", "valid"):
        np.testing.assert_allclose(getattr(back.camera, name), getattr(result.camera, name), atol=1e-6)
    assert back.camera.scale == pytest.approx(1.7) and back.camera.scale_source == "metric-depth:test"
    assert len(back.people) == 2
    for a, b in zip(back.people, result.people):
        assert a.track_id == b.track_id and a.name == b.name and a.body_model == b.body_model
        for name in ("frames", "global_orient_world", "global_orient_cam", "body_pose", "betas", "transl_world",
                     "transl_cam", "joints_world", "joints_cam", "confidence", "contacts", "rest_joints"):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), atol=1e-6, err_msg=name)


def test_joints_follow_from_rest_skeleton_and_rotations(tmp_path, rng):
    back = load_result(save_result(random_result(rng), tmp_path / "r.npz"))
    for p in back.people:
        joints, _ = forward_kinematics(p.rest_joints, p.rotations, p.transl_world)
        np.testing.assert_allclose(joints, p.joints_world, atol=1e-5)


def test_write_is_atomic_and_leaves_no_partial_file(tmp_path, rng, monkeypatch):
    path = tmp_path / "shot.npz"
    save_result(random_result(rng), path)
    before = path.read_bytes()

    def broken_savez(fh, **arrays):
        fh.write(b"half a zip")
        raise KeyboardInterrupt

    monkeypatch.setattr(np, "savez", broken_savez)
    with pytest.raises(KeyboardInterrupt):
        save_result(random_result(rng), path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["shot.npz"]


def test_invalid_result_is_refused_before_writing(tmp_path, rng):
    result = random_result(rng)
    result.people[0].joints_world[3, 4, 1] = np.nan
    with pytest.raises(ResultFileError, match=r"people/0/joints_world.*non-finite"):
        save_result(result, tmp_path / "bad.npz")
    assert not (tmp_path / "bad.npz").exists()


@pytest.mark.parametrize("field, mutate, message", [
    ("camera/R", lambda a: a[:-1], r"field 'camera/R' has shape \(29, 3, 3\), expected \(30, 3, 3\)"),
    ("people/1/body_pose", lambda a: a[:, :22], r"field 'people/1/body_pose' has shape"),
    ("people/0/joints_cam", lambda a: np.where(a > 0.5, np.nan, a), r"field 'people/0/joints_cam' has \d+ non-finite"),
    ("camera/t", lambda a: np.full_like(a, np.inf), r"field 'camera/t' has 90 non-finite"),
    ("people/0/frames", lambda a: a.astype(np.float32), r"field 'people/0/frames' has dtype float32, expected integer"),
    ("people/0/frames", lambda a: a[::-1].copy(), r"field 'people/0/frames' must be strictly increasing"),
    ("camera/R", lambda a: a * 2.0, r"field 'camera/R' holds matrices that are not rotations"),
    ("camera/valid", lambda a: a.astype(np.uint8), r"field 'camera/valid' has dtype uint8, expected bool"),
])
def test_corrupted_field_names_file_and_field(tmp_path, rng, field, mutate, message):
    path = save_result(random_result(rng), tmp_path / "shot.npz")
    arrays = _arrays(path)
    arrays[field] = mutate(arrays[field])
    _rewrite(path, arrays)
    with pytest.raises(ResultFileError, match=message) as info:
        load_result(path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize("field", ["camera/t", "people/1/contacts", "header"])
def test_missing_field(tmp_path, rng, field):
    path = save_result(random_result(rng), tmp_path / "shot.npz")
    arrays = _arrays(path)
    del arrays[field]
    _rewrite(path, arrays)
    with pytest.raises(ResultFileError, match=f"{path}: missing field '{field}'"):
        load_result(path)


def _edit_header(path, edit):
    arrays = _arrays(path)
    header = json.loads(arrays["header"].tobytes())
    edit(header)
    arrays["header"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    _rewrite(path, arrays)


def test_newer_version_is_refused_with_advice(tmp_path, rng):
    path = save_result(random_result(rng), tmp_path / "shot.npz")
    _edit_header(path, lambda h: h.update(version=FORMAT_VERSION + 1))
    with pytest.raises(ResultFileError, match="newer than this reader"):
        load_result(path)


@pytest.mark.parametrize("edit, message", [
    (lambda h: h.update(format="something-else"), "header.format"),
    (lambda h: h.update(version="1"), "header.version"),
    (lambda h: h["source"].update(fps=0), "source.fps"),
    (lambda h: h["source"].update(frame_range=[10, 5]), "source.frame_range"),
    (lambda h: h["source"].update(capture_fps=-120), "source.capture_fps"),
    (lambda h: h["source"].pop("fps"), "malformed header"),
    (lambda h: h["backends"].update(teleport="x"), "unknown stage"),
])
def test_bad_header_values(tmp_path, rng, edit, message):
    path = save_result(random_result(rng), tmp_path / "shot.npz")
    _edit_header(path, edit)
    with pytest.raises(ResultFileError, match=message):
        load_result(path)


def test_capture_rate_round_trips_and_sets_the_clock(tmp_path, rng):
    result = random_result(rng)
    assert result.source.capture_fps is None and result.source.clock_fps == result.source.fps
    plain = save_result(result, tmp_path / "plain.npz")
    assert "capture_fps" not in json.loads(_arrays(plain)["header"].tobytes())["source"]   # readers before it
    result.source.capture_fps = 120.0
    back = load_result(save_result(result, tmp_path / "slow.npz"))
    assert back.source.capture_fps == 120.0 and back.source.clock_fps == 120.0 and back.source.fps == result.source.fps


def test_a_zoom_round_trips_in_version_2_and_a_fixed_lens_stays_version_1(tmp_path, rng):
    result = random_result(rng)
    plain = save_result(result, tmp_path / "plain.npz")
    assert json.loads(_arrays(plain)["header"].tobytes())["version"] == 1      # readers before the zoom
    assert load_result(plain).camera.focal_scale is None
    result.camera.focal_scale = np.linspace(1.0, 1.5, 30)
    zoom = save_result(result, tmp_path / "zoom.npz")
    assert json.loads(_arrays(zoom)["header"].tobytes())["version"] == FORMAT_VERSION == 2
    back = load_result(zoom)
    np.testing.assert_allclose(back.camera.focal_scale, result.camera.focal_scale)
    assert "zooms 1.00-1.50x of that" in format_summary(summarize(back))
    K = back.camera.intrinsics_at([0, 29])
    np.testing.assert_allclose(K[:, 0], [1000.0, 1500.0])
    np.testing.assert_allclose(K[:, 2], 640.5)
    arrays = _arrays(zoom)
    arrays["camera/focal_scale"] = arrays["camera/focal_scale"][:-1]
    _rewrite(zoom, arrays)
    with pytest.raises(ResultFileError, match=r"field 'camera/focal_scale' has shape \(29,\), expected \(30\)"):
        load_result(zoom)
    arrays["camera/focal_scale"] = np.zeros(30)
    _rewrite(zoom, arrays)
    with pytest.raises(ResultFileError, match="camera/focal_scale' has a non-positive value"):
        load_result(zoom)


def test_truncated_and_foreign_files(tmp_path, rng):
    path = save_result(random_result(rng), tmp_path / "shot.npz")
    data = path.read_bytes()
    for cut in (len(data) // 2, 100, 0):
        (tmp_path / "cut.npz").write_bytes(data[:cut])
        with pytest.raises(ResultFileError, match=r"cut.npz: not a readable result file"):
            load_result(tmp_path / "cut.npz")
    (tmp_path / "text.npz").write_text("hello")
    with pytest.raises(ResultFileError, match="not a readable result file"):
        load_result(tmp_path / "text.npz")
    with pytest.raises(ResultFileError, match="no such result file"):
        load_result(tmp_path / "missing.npz")
    with zipfile.ZipFile(tmp_path / "foreign.npz", "w") as zf:
        zf.writestr("other.npy", b"")
    with pytest.raises(ResultFileError):
        load_result(tmp_path / "foreign.npz")


def test_file_needs_no_pickle(tmp_path, rng):
    path = save_result(random_result(rng), tmp_path / "shot.npz")
    with np.load(path, allow_pickle=False) as z:
        assert all(z[k].dtype != object for k in z.files)


def test_inspect_summary(tmp_path, rng):
    result = random_result(rng)
    summary = summarize(load_result(save_result(result, tmp_path / "shot.npz")))
    assert summary["frames"] == 30 and summary["frame_range"] == [5, 35] and summary["fps"] == pytest.approx(29.97)
    assert summary["people"][0]["detected_frames"] == 30 and summary["people"][1]["frame_range"] == [6, 32]
    assert summary["scale_source"] == "metric-depth:test"
    text = format_summary(summary)
    assert "29.970 fps)" in text and "#10" in text and "a warning" in text
    result.source.capture_fps = 240.0
    text = format_summary(summarize(load_result(save_result(result, tmp_path / "slow.npz"))))
    assert "29.970 fps, filmed at 240)" in text and "the footage fits" not in text
    result.extra["camera_stats"] = {"focal_consistent_px": [432.3, 1008.7], "focal_consistent_open": [True, False]}
    text = format_summary(summarize(load_result(save_result(result, tmp_path / "loose.npz"))))
    assert "; the footage fits <=432 to 1009 px" in text and "lens      " not in text
    result.extra["lens"] = {"model": "fisheye-equidistant", "focal_px": 306.8, "focal_source": "plumb-line",
                            "undistorted_video": "/takes/shot.undistorted.mp4", "undistorted_first_frame": 5}
    summary = summarize(load_result(save_result(result, tmp_path / "fisheye.npz")))
    assert summary["lens"]["undistorted_first_frame"] == 5
    assert ("lens      fisheye (equidistant), 306.8 px (plumb-line); undistorted frames in "
            "/takes/shot.undistorted.mp4") in format_summary(summary)


def test_cli_inspect(tmp_path, rng, capsys):
    from tram_engine.cli import main

    path = save_result(random_result(rng), tmp_path / "shot.npz")
    assert main(["inspect", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["people"][1]["id"] == 11
    (tmp_path / "bad.npz").write_bytes(b"PK\x03\x04broken")
    assert main(["inspect", str(tmp_path / "bad.npz")]) == 2
    assert "bad.npz: not a readable result file" in capsys.readouterr().err


def test_a_saved_result_gets_the_usual_file_mode(tmp_path, rng):
    import os
    import stat

    from helpers.synthetic import random_result
    from tram_engine.contract import save_result

    umask = os.umask(0o022)
    try:
        path = save_result(random_result(rng, num_frames=5), tmp_path / "take.npz")
    finally:
        os.umask(umask)
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o644
