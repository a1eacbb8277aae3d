import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from helpers.synthetic import synthetic_smpl_arrays, write_official_folder, write_smpl_pkl
from tram_engine.body.smpl_model import SmplModelError, load_smpl_model
from tram_engine.contract import ResultFileError, load_result, save_result
from tram_engine.importers.official import import_official_folder, jpeg_size
from tram_engine.skeleton import SMPL_PARENTS
from tram_engine.world.compose import SOLE_BELOW_FOOT_JOINTS_M

ROOT = Path(__file__).resolve().parents[2]


def independent_joints(rest, rotmats, transl):
    """SMPL joints by chaining 4x4 transforms per frame (a different route from forward_kinematics)."""
    out = np.zeros(rotmats.shape[:2] + (3,))
    for m in range(rotmats.shape[0]):
        T = [None] * 24
        for j in range(24):
            local = np.eye(4)
            local[:3, :3] = rotmats[m, j]
            local[:3, 3] = rest[j] - (rest[SMPL_PARENTS[j]] if j else 0)
            T[j] = local if j == 0 else T[SMPL_PARENTS[j]] @ local
            out[m, j] = T[j][:3, 3] + transl[m]
    return out


@pytest.fixture
def smpl_file(tmp_path, rng):
    arrays = synthetic_smpl_arrays(rng)
    return write_smpl_pkl(tmp_path / "SMPL_NEUTRAL.pkl", arrays), arrays


def test_smpl_pkl_reads_without_chumpy_and_scipy(smpl_file, rng):
    path, arrays = smpl_file
    model = load_smpl_model(path)
    np.testing.assert_allclose(model.J_regressor, arrays["J_regressor"])
    betas = rng.normal(size=10)
    expected = arrays["J_regressor"] @ (arrays["v_template"] + arrays["shapedirs"] @ betas)
    np.testing.assert_allclose(model.rest_joints(betas), expected, atol=1e-12)


def test_smpl_bad_files(tmp_path):
    (tmp_path / "junk.pkl").write_bytes(b"not a pickle")
    with pytest.raises(SmplModelError, match="junk.pkl: not a readable SMPL model file"):
        load_smpl_model(tmp_path / "junk.pkl")
    np.savez(tmp_path / "partial.npz", v_template=np.zeros((5, 3)))
    with pytest.raises(SmplModelError, match="missing shapedirs"):
        load_smpl_model(tmp_path / "partial.npz")
    with pytest.raises(SmplModelError, match="not found"):
        load_smpl_model(tmp_path / "nope.pkl")


def test_current_layout_matches_independent_composition(tmp_path, rng, smpl_file):
    path, arrays = smpl_file
    folder = tmp_path / "results" / "walk"
    truth = write_official_folder(folder, rng)
    result = import_official_folder(folder, fps=25.0, smpl_model=load_smpl_model(path))
    assert result.source.fps == 25.0 and result.source.frame_range == (0, 40)
    assert (result.source.width, result.source.height) == (640, 360)
    np.testing.assert_allclose(result.camera.intrinsics, [900, 900, 320, 180])
    assert [p.track_id for p in result.people] == [0, 2]
    A = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], dtype=np.float64)  # y-up -> z-up
    shift = result.extra["floor_shift_m"]
    all_feet = []
    for person in result.people:
        hps = truth["tracks"][person.track_id]
        betas = hps["pred_shape"].astype(np.float64).mean(0)
        rest = arrays["J_regressor"] @ (arrays["v_template"] + arrays["shapedirs"] @ betas)
        cam_joints = independent_joints(rest, hps["pred_rotmat"].astype(np.float64), hps["pred_trans"][:, 0])
        f = hps["frame"]
        world_yup = np.einsum("mij,mkj->mki", truth["world_R"][f].astype(np.float64), cam_joints) + \
            truth["world_T"][f][:, None].astype(np.float64)
        expected = world_yup @ A.T + np.array([0, 0, shift])
        np.testing.assert_allclose(person.joints_world, expected, atol=1e-5)
        np.testing.assert_allclose(person.joints_cam, cam_joints, atol=1e-5)
        np.testing.assert_allclose(person.rest_joints, rest, atol=1e-9)
        all_feet.append(expected[:, [7, 8, 10, 11], 2].min(1))
    # the floor rule: 5th percentile of the lowest foot joint, less the sole offset, goes to z = 0
    assert np.percentile(np.concatenate(all_feet), 5) - SOLE_BELOW_FOOT_JOINTS_M == pytest.approx(0, abs=1e-9)
    cam_expected = truth["world_T"].astype(np.float64) @ A.T + np.array([0, 0, shift])
    np.testing.assert_allclose(result.camera.t, cam_expected, atol=1e-6)
    np.testing.assert_allclose(result.camera.R, A @ truth["world_R"].astype(np.float64), atol=1e-6)
    # the composed file satisfies the contract (validated on save and load)
    back = load_result(save_result(result, tmp_path / "walk.npz"))
    np.testing.assert_allclose(back.people[1].joints_world, result.people[1].joints_world, atol=1e-5)


@pytest.mark.parametrize("layout", ["no-gravity", "legacy-npz"])
def test_older_layouts_use_the_first_camera_world(tmp_path, rng, layout):
    folder = tmp_path / "old"
    truth = write_official_folder(folder, rng, layout=layout)
    result = import_official_folder(folder, fps=30.0)
    A = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], dtype=np.float64)  # OpenCV first camera -> z-up
    shift = result.extra["floor_shift_m"]
    np.testing.assert_allclose(result.camera.t, truth["pred_T"].astype(np.float64) @ A.T + [0, 0, shift], atol=1e-5)
    np.testing.assert_allclose(result.camera.R, A @ truth["pred_R"].astype(np.float64), atol=1e-6)
    assert any("gravity" in w for w in result.warnings)
    assert any("generic" in w for w in result.warnings)  # no SMPL file given


def test_import_needs_fps_and_a_tram_folder(tmp_path, rng):
    folder = tmp_path / "seq"
    write_official_folder(folder, rng)
    with pytest.raises(ResultFileError, match="frame rate unknown"):
        import_official_folder(folder, fps=None)
    with pytest.raises(ResultFileError, match="not a TRAM results folder"):
        import_official_folder(tmp_path, fps=30)


def test_broken_track_file_is_named(tmp_path, rng):
    import torch

    folder = tmp_path / "seq"
    write_official_folder(folder, rng)
    np.save(folder / "hps" / "hps_track_7.npy", {"pred_rotmat": torch.zeros(3, 24, 3, 3)}, allow_pickle=True)
    with pytest.raises(ResultFileError, match=r"hps_track_7.npy: missing field 'pred_shape'"):
        import_official_folder(folder, fps=30)


def test_hostile_pickle_is_refused(tmp_path, rng):
    folder = tmp_path / "seq"
    write_official_folder(folder, rng)

    class Evil:
        def __reduce__(self):
            return (subprocess.call, (["true"],))

    np.save(folder / "camera.npy", {"pred_cam_R": Evil()}, allow_pickle=True)
    with pytest.raises(Exception, match="refusing to load"):
        import_official_folder(folder, fps=30)


def test_import_runs_without_torch(tmp_path, rng):
    folder = tmp_path / "seq"
    write_official_folder(folder, rng)
    script = (
        "import sys; sys.modules['torch'] = None\n"
        "from tram_engine.importers.official import import_official_folder\n"
        f"r = import_official_folder({str(folder)!r}, fps=24.0)\n"
        "print(len(r.people), r.people[0].joints_world.shape)\n"
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[0] == "2"


def test_jpeg_size_reader(tmp_path):
    import cv2

    cv2.imwrite(str(tmp_path / "0000.jpg"), np.zeros((37, 53, 3), np.uint8))
    assert jpeg_size(tmp_path / "0000.jpg") == (53, 37)


def test_cli_import_tram(tmp_path, rng, smpl_file, capsys):
    from tram_engine.cli import main

    folder = tmp_path / "seq"
    write_official_folder(folder, rng)
    out = tmp_path / "seq.npz"
    assert main(["import-tram", str(folder), "-o", str(out), "--fps", "29.97", "--smpl", str(smpl_file[0])]) == 0
    assert load_result(out).source.fps == pytest.approx(29.97)
    assert main(["import-tram", str(folder), "-o", str(out)]) == 2
    assert "frame rate unknown" in capsys.readouterr().err
