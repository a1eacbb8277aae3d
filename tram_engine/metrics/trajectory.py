"""Camera trajectories: TUM / KITTI / EuRoC files, timestamp association, ATE.

ATE follows the TUM benchmark: associate stamps, align estimated positions onto the ground truth
(SE(3), Sim(3) or none; Umeyama), then statistics of the per-pose position error.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..geometry import Sim3, matrix_to_quat, quat_to_matrix, umeyama

FORMATS = ("tum", "kitti", "euroc")


class TrajectoryFileError(ValueError):
    pass


@dataclass
class Trajectory:
    stamps: np.ndarray      # (N,) seconds (or frame index for KITTI)
    positions: np.ndarray   # (N,3)
    rotations: np.ndarray   # (N,3,3) orientation part of the pose

    def __len__(self) -> int:
        return len(self.stamps)


def read_trajectory(path: str | Path, fmt: str = "tum") -> Trajectory:
    path = Path(path)
    if fmt not in FORMATS:
        raise TrajectoryFileError(f"unknown trajectory format {fmt!r} (choose from {', '.join(FORMATS)})")
    if not path.is_file():
        raise TrajectoryFileError(f"{path}: no such trajectory file")
    delimiter = "," if fmt == "euroc" else None
    rows = []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        try:
            rows.append([float(v) for v in (line.split(delimiter) if delimiter else line.split())])
        except ValueError as exc:
            raise TrajectoryFileError(f"{path}:{lineno}: not a number in a {fmt} row ({exc})") from exc
    if not rows:
        raise TrajectoryFileError(f"{path}: no poses")
    width = {"tum": 8, "kitti": 12, "euroc": 8}[fmt]
    if any(len(r) < width for r in rows):
        raise TrajectoryFileError(f"{path}: {fmt} rows need at least {width} columns")
    data = np.array([r[:width] for r in rows], dtype=np.float64)
    if fmt == "tum":
        q_wxyz = data[:, [7, 4, 5, 6]]
        return Trajectory(data[:, 0], data[:, 1:4], quat_to_matrix(q_wxyz))
    if fmt == "euroc":
        return Trajectory(data[:, 0] * 1e-9, data[:, 1:4], quat_to_matrix(data[:, 4:8]))
    poses = data.reshape(-1, 3, 4)
    return Trajectory(np.arange(len(poses), dtype=np.float64), poses[:, :, 3], poses[:, :, :3])


def write_tum(path: str | Path, stamps: np.ndarray, positions: np.ndarray, rotations: np.ndarray) -> None:
    q = matrix_to_quat(rotations)  # w x y z
    with open(path, "w") as fh:
        fh.write("# t tx ty tz qx qy qz qw (camera-to-world)\n")
        for t, p, qq in zip(stamps, positions, q):
            fh.write(f"{t:.6f} {p[0]:.9f} {p[1]:.9f} {p[2]:.9f} {qq[1]:.9f} {qq[2]:.9f} {qq[3]:.9f} {qq[0]:.9f}\n")


def associate(first: np.ndarray, second: np.ndarray, max_difference: float = 0.02,
              offset: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """TUM association: candidate pairs closer than max_difference, taken greedily by increasing
    time difference, each stamp used once. Returns index arrays (i into first, j into second),
    sorted by the first stamps."""
    a = np.asarray(first, dtype=np.float64)
    b = np.asarray(second, dtype=np.float64) + offset
    order_b = np.argsort(b, kind="stable")
    b_sorted = b[order_b]
    cand_i, cand_j, cand_d = [], [], []
    lo = np.searchsorted(b_sorted, a - max_difference, side="left")
    hi = np.searchsorted(b_sorted, a + max_difference, side="right")
    for i in range(len(a)):
        for k in range(lo[i], hi[i]):
            d = abs(a[i] - b_sorted[k])
            if d < max_difference:
                cand_i.append(i)
                cand_j.append(order_b[k])
                cand_d.append(d)
    order = np.argsort(np.asarray(cand_d), kind="stable")
    used_a, used_b = set(), set()
    pairs = []
    for idx in order:
        i, j = cand_i[idx], cand_j[idx]
        if i in used_a or j in used_b:
            continue
        used_a.add(i)
        used_b.add(j)
        pairs.append((i, j))
    pairs.sort()
    if not pairs:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    ii, jj = np.array(pairs, dtype=np.int64).T
    return ii, jj


def align_trajectory(est_positions: np.ndarray, gt_positions: np.ndarray, mode: str) -> Sim3:
    """Transform that maps estimated positions onto the ground truth: 'se3', 'sim3' or 'none'."""
    if mode == "none":
        return Sim3(np.eye(3), np.zeros(3), 1.0)
    if mode not in ("se3", "sim3"):
        raise ValueError(f"unknown alignment {mode!r} (se3, sim3 or none)")
    if len(est_positions) < 3:
        raise ValueError(f"alignment needs at least 3 pose pairs, got {len(est_positions)}")
    return umeyama(est_positions, gt_positions, with_scale=(mode == "sim3"))


def error_statistics(errors: np.ndarray) -> dict:
    e = np.asarray(errors, dtype=np.float64)
    return {
        "rmse": float(np.sqrt(np.mean(e * e))),
        "mean": float(np.mean(e)),
        "median": float(np.median(e)),
        "std": float(np.std(e)),
        "min": float(np.min(e)),
        "max": float(np.max(e)),
    }


def absolute_trajectory_error(est: Trajectory, gt: Trajectory, align: str = "se3",
                              max_difference: float = 0.02, by_index: bool = False) -> dict:
    """ATE of `est` against `gt`: statistics in metres, pair count and the alignment scale."""
    if by_index:
        if len(est) != len(gt):
            raise ValueError(f"index association needs equal lengths, got {len(est)} and {len(gt)} poses")
        i = j = np.arange(len(est))
    else:
        i, j = associate(est.stamps, gt.stamps, max_difference)
    if len(i) == 0:
        raise ValueError("no matching timestamps between the estimate and the ground truth "
                         f"(max difference {max_difference} s)")
    P, Q = est.positions[i], gt.positions[j]
    transform = align_trajectory(P, Q, align)
    errors = np.linalg.norm(transform.apply(P) - Q, axis=1)
    stats = error_statistics(errors)
    stats.update({"pairs": int(len(i)), "scale": float(transform.s), "align": align})
    return stats
