import json

import numpy as np
import pytest

from conftest import shared_data
from helpers.synthetic import random_rotations
from tram_engine.metrics import (Trajectory, absolute_trajectory_error, associate, read_trajectory, write_tum)


def _traj(rng, n=50):
    stamps = np.arange(n) * 0.1
    return Trajectory(stamps, np.cumsum(rng.normal(size=(n, 3)), 0), random_rotations(rng, (n,)))


def test_identical_trajectories_give_zero(rng):
    t = _traj(rng)
    for align in ("se3", "sim3", "none"):
        stats = absolute_trajectory_error(t, t, align)
        assert stats["rmse"] == pytest.approx(0, abs=1e-12) and stats["pairs"] == 50


def test_known_offsets(rng):
    gt = _traj(rng)
    shifted = Trajectory(gt.stamps, gt.positions + [0.3, 0.0, 0.4], gt.rotations)
    assert absolute_trajectory_error(shifted, gt, "none")["rmse"] == pytest.approx(0.5)
    assert absolute_trajectory_error(shifted, gt, "se3")["rmse"] == pytest.approx(0, abs=1e-9)
    R = random_rotations(rng, ())
    similar = Trajectory(gt.stamps, 0.25 * gt.positions @ R.T + 3.0, gt.rotations)
    stats = absolute_trajectory_error(similar, gt, "sim3")
    assert stats["rmse"] == pytest.approx(0, abs=1e-9) and stats["scale"] == pytest.approx(4.0)
    assert absolute_trajectory_error(similar, gt, "se3")["rmse"] > 0.1


def test_association_is_greedy_by_time_difference():
    first = np.array([0.0, 0.1, 0.2, 0.3])
    second = np.array([0.005, 0.012, 0.195, 0.5])
    i, j = associate(first, second, 0.02)
    # 0.0 takes 0.005 (closer than 0.012); 0.2 takes 0.195; 0.1, 0.3 have no partner
    assert i.tolist() == [0, 2] and j.tolist() == [0, 2]
    i, j = associate(np.array([0.0, 0.01]), np.array([0.008]), 0.02)
    assert i.tolist() == [1] and j.tolist() == [0]  # 0.01 is 0.002 away, 0.0 is 0.008 away


def test_tum_write_read_round_trip(tmp_path, rng):
    t = _traj(rng)
    write_tum(tmp_path / "t.txt", t.stamps, t.positions, t.rotations)
    back = read_trajectory(tmp_path / "t.txt")
    np.testing.assert_allclose(back.positions, t.positions, atol=1e-8)
    np.testing.assert_allclose(back.rotations, t.rotations, atol=1e-8)


def test_bad_trajectory_files(tmp_path):
    from tram_engine.metrics.trajectory import TrajectoryFileError

    (tmp_path / "a.txt").write_text("0 1 2 3\n")
    with pytest.raises(TrajectoryFileError, match="a.txt: tum rows need at least 8 columns"):
        read_trajectory(tmp_path / "a.txt")
    (tmp_path / "b.txt").write_text("0 1 2 x 0 0 0 1\n")
    with pytest.raises(TrajectoryFileError, match="b.txt:1: not a number"):
        read_trajectory(tmp_path / "b.txt")


def test_golden_dynaslam_walking_xyz():
    root = shared_data("tum_fr3_walking_xyz")
    est = read_trajectory(root / "estimates_dynaslam" / "fr3_walk_xyz" / "CameraTrajectory_0.txt")
    gt = read_trajectory(root / "groundtruth.txt")
    stats = absolute_trajectory_error(est, gt, "se3")
    assert stats["pairs"] == 757
    expected = {"rmse": 0.016314, "mean": 0.013869, "median": 0.012152, "std": 0.008590, "min": 0.001626,
                "max": 0.057244}
    for key, value in expected.items():
        assert stats[key] == pytest.approx(value, abs=5e-7), key


@pytest.mark.parametrize("est, gt, fmt, align, pairs, rmse, scale", [
    ("freiburg1_xyz-rgbdslam.txt", "freiburg1_xyz-groundtruth.txt", "tum", "se3", 786, 0.013473, None),
    ("fr2_desk_ORB.txt", "fr2_desk_groundtruth.txt", "tum", "se3", 2223, 0.008144, None),
    ("freiburg1_xyz-ORB_kf_mono.txt", "freiburg1_xyz-groundtruth.txt", "tum", "sim3", 32, 0.009755, 1.1056),
    ("fr2_desk_ORB_kf_mono.txt", "fr2_desk_groundtruth.txt", "tum", "sim3", 122, 0.007900, 2.2283),
    ("V102.txt", "V102_groundtruth.csv", "euroc", "se3", 798, 0.091734, None),
    ("V102.txt", "V102_groundtruth.csv", "euroc", "sim3", 798, 0.083847, None),
])
def test_evo_reference_numbers(est, gt, fmt, align, pairs, rmse, scale):
    root = shared_data("evo_trajectory_refs")
    stats = absolute_trajectory_error(read_trajectory(root / est), read_trajectory(root / gt, fmt), align)
    assert stats["pairs"] == pairs
    assert stats["rmse"] == pytest.approx(rmse, abs=5e-7)
    if scale:
        assert stats["scale"] == pytest.approx(scale, abs=5e-5)


def test_cli_eval_traj_json(capsys):
    from tram_engine.cli import main

    root = shared_data("tum_fr3_walking_xyz")
    code = main(["eval-traj", "--est", str(root / "estimates_dynaslam/fr3_walk_xyz/CameraTrajectory_0.txt"),
                 "--gt", str(root / "groundtruth.txt"), "--format", "tum", "--align", "se3", "--json"])
    assert code == 0
    stats = json.loads(capsys.readouterr().out)
    assert stats["pairs"] == 757 and round(stats["rmse"], 6) == 0.016314


def test_cli_kitti_by_index(tmp_path, rng, capsys):
    from tram_engine.cli import main

    t = _traj(rng, 20)
    rows = np.concatenate([t.rotations, t.positions[:, :, None]], axis=2).reshape(20, 12)
    np.savetxt(tmp_path / "gt.txt", rows)
    np.savetxt(tmp_path / "est.txt", rows + np.tile([0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0, 0, 0], (20, 1)))
    assert main(["eval-traj", "--est", str(tmp_path / "est.txt"), "--gt", str(tmp_path / "gt.txt"),
                 "--format", "kitti", "--align", "none", "--json"]) == 0
    stats = json.loads(capsys.readouterr().out)
    assert stats["pairs"] == 20 and stats["rmse"] == pytest.approx(1.0)
