"""Read SMPL model files (official .pkl without chumpy, or .npz) into numpy arrays.

numpy-only so that the Blender extension can compute rest skeletons from the user's model.
"""

from __future__ import annotations

import pickle
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..contract.safe_pickle import load_pickle
from ..skeleton import SMPL_PARENTS

_REQUIRED = ("v_template", "shapedirs", "J_regressor", "weights", "kintree_table", "f")


class SmplModelError(ValueError):
    pass


@dataclass
class SmplModelData:
    path: str
    v_template: np.ndarray    # (V,3)
    shapedirs: np.ndarray     # (V,3,B)
    posedirs: np.ndarray      # (V,3,207) (or (V*3,207) flattened in some files)
    J_regressor: np.ndarray   # (24,V) dense
    weights: np.ndarray       # (V,24)
    parents: np.ndarray       # (24,)
    faces: np.ndarray         # (T,3)

    @property
    def num_betas(self) -> int:
        return self.shapedirs.shape[-1]

    def shaped_vertices(self, betas: np.ndarray) -> np.ndarray:
        betas = np.asarray(betas, dtype=np.float64)
        n = min(betas.shape[-1], self.num_betas)
        return self.v_template + np.einsum("vcb,...b->...vc", self.shapedirs[..., :n], betas[..., :n])

    def rest_joints(self, betas: np.ndarray) -> np.ndarray:
        """J(betas): (...,24,3) rest joints in SMPL's canonical frame."""
        return np.einsum("jv,...vc->...jc", self.J_regressor, self.shaped_vertices(betas))


def load_smpl_model(path: str | Path) -> SmplModelData:
    path = Path(path)
    if not path.is_file():
        raise SmplModelError(f"{path}: SMPL model file not found")
    try:
        if path.suffix == ".npz":
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        else:
            data = load_pickle(path)
    except (pickle.UnpicklingError, EOFError, zipfile.BadZipFile, OSError, ValueError, KeyError, TypeError) as exc:
        raise SmplModelError(f"{path}: not a readable SMPL model file ({exc})") from exc
    if not isinstance(data, dict):
        raise SmplModelError(f"{path}: not an SMPL model file (top-level object is {type(data).__name__})")
    missing = [k for k in _REQUIRED if k not in data]
    if missing:
        raise SmplModelError(f"{path}: not an SMPL model file, missing {', '.join(missing)}")
    try:
        v = np.asarray(data["v_template"], dtype=np.float64)
        shapedirs = np.asarray(data["shapedirs"], dtype=np.float64)
        posedirs = np.asarray(data.get("posedirs", np.zeros((v.shape[0], 3, 0))), dtype=np.float64)
        J_reg = np.asarray(data["J_regressor"], dtype=np.float64)
        weights = np.asarray(data["weights"], dtype=np.float64)
        kintree = np.asarray(data["kintree_table"]).astype(np.int64)
        faces = np.asarray(data["f"]).astype(np.int64)
    except (TypeError, ValueError) as exc:
        raise SmplModelError(f"{path}: SMPL arrays could not be read ({exc})") from exc
    V = v.shape[0]
    checks = [
        ("v_template", v.shape == (V, 3)),
        ("shapedirs", shapedirs.ndim == 3 and shapedirs.shape[:2] == (V, 3)),
        ("J_regressor", J_reg.shape == (24, V)),
        ("weights", weights.shape == (V, 24)),
        ("kintree_table", kintree.shape == (2, 24)),
        ("f", faces.ndim == 2 and faces.shape[1] == 3 and faces.max(initial=0) < V),
    ]
    for name, ok in checks:
        if not ok:
            raise SmplModelError(f"{path}: field '{name}' has an unexpected shape for a {V}-vertex SMPL model")
    parents = kintree[0].copy()
    parents[0] = -1
    if tuple(parents) != SMPL_PARENTS:
        raise SmplModelError(f"{path}: kinematic tree differs from SMPL's 24-joint tree (SMPL-H/X files are not SMPL)")
    if not all(np.all(np.isfinite(a)) for a in (v, shapedirs, J_reg, weights)):
        raise SmplModelError(f"{path}: SMPL arrays contain NaN or inf")
    return SmplModelData(str(path), v, shapedirs, posedirs, J_reg, weights, parents, faces)
