"""SMPL in batched torch: blend shapes, pose correctives, linear blend skinning, joint sets.

Reads the user's model file through `smpl_model.load_smpl_model` (official .pkl without chumpy,
or .npz), or the `smpl.*` buffers that VIMO's checkpoint carries. Rotations come in as matrices,
as TRAM passes them (pose2rot off).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ..skeleton import SMPL_PARENTS
from .smpl_model import SmplModelData, SmplModelError, load_smpl_model

# Vertex ids of the 21 extra joints SMPL layers append after the 24 skeleton joints (the 6890-vertex
# topology): nose, right/left eye, right/left ear, left big toe, small toe, heel, right big toe, small
# toe, heel, then the left and right finger tips (thumb, index, middle, ring, little).
EXTRA_JOINT_VERTICES = (332, 6260, 2800, 4071, 583, 3216, 3226, 3387, 6617, 6624, 6787,
                        2746, 2319, 2445, 2556, 2673, 6191, 5782, 5905, 6016, 6133)
SMPL_NUM_VERTICES = 6890


@dataclass
class SmplOutput:
    vertices: torch.Tensor          # (B,V,3)
    joints: torch.Tensor            # (B,24+E,3): skeleton joints, then vertex-selected extras
    rest_joints: torch.Tensor       # (B,24,3) J(betas), before posing
    global_rotations: torch.Tensor  # (B,24,3,3)
    extra_regressed: torch.Tensor | None = None   # (B,K,3) from J_regressor_extra, when loaded


class SMPLLayer(nn.Module):
    def __init__(self, v_template, shapedirs, posedirs, J_regressor, lbs_weights, faces,
                 parents=SMPL_PARENTS, extra_joint_vertices=None, J_regressor_extra=None,
                 dtype: torch.dtype = torch.float32):
        super().__init__()
        V = len(v_template)
        posedirs = np.asarray(posedirs)
        if posedirs.size == 0:
            posedirs = np.zeros((V, 3, 207))
        posedirs = posedirs.reshape(V, 3, -1)
        if extra_joint_vertices is None:
            extra_joint_vertices = EXTRA_JOINT_VERTICES if V == SMPL_NUM_VERTICES else ()

        def buf(name, value, kind=dtype):
            self.register_buffer(name, torch.as_tensor(np.asarray(value), dtype=kind), persistent=False)

        buf("v_template", v_template)
        buf("shapedirs", shapedirs)
        buf("posedirs", posedirs)
        buf("J_regressor", J_regressor)
        buf("lbs_weights", lbs_weights)
        buf("faces", np.asarray(faces, dtype=np.int64), torch.int64)
        buf("extra_vertex_ids", np.asarray(extra_joint_vertices, dtype=np.int64), torch.int64)
        self.parents = tuple(int(p) for p in parents)
        if J_regressor_extra is not None:
            buf("J_regressor_extra", J_regressor_extra)
        else:
            self.J_regressor_extra = None

    @classmethod
    def from_model(cls, model: SmplModelData, **kwargs) -> "SMPLLayer":
        return cls(model.v_template, model.shapedirs, model.posedirs, model.J_regressor, model.weights,
                   model.faces, parents=model.parents, **kwargs)

    @classmethod
    def from_file(cls, path: str | Path, J_regressor_extra: str | Path | None = None, **kwargs) -> "SMPLLayer":
        extra = None
        if J_regressor_extra is not None:
            extra = np.load(J_regressor_extra, allow_pickle=False)
        return cls.from_model(load_smpl_model(path), J_regressor_extra=extra, **kwargs)

    @classmethod
    def from_vimo_state(cls, state: dict, source: str = "checkpoint", **kwargs) -> "SMPLLayer":
        """The SMPL buffers VIMO's trainer saved with the model (`smpl.*`), for users without the pkl."""
        need = ("v_template", "shapedirs", "posedirs", "J_regressor", "lbs_weights", "faces_tensor")
        missing = [n for n in need if f"smpl.{n}" not in state]
        if missing:
            raise SmplModelError(f"{source}: no SMPL buffers in the checkpoint (missing smpl.{missing[0]})")
        arr = {n: state[f"smpl.{n}"].detach().cpu().numpy() for n in need}
        V = arr["v_template"].shape[0]
        posedirs = arr["posedirs"].reshape(-1, V, 3).transpose(1, 2, 0)   # stored as (207, V*3)
        extra = state.get("smpl.J_regressor_extra")
        parents = state.get("smpl.parents")
        parents = SMPL_PARENTS if parents is None else [-1] + [int(p) for p in parents[1:]]
        return cls(arr["v_template"], arr["shapedirs"], posedirs, arr["J_regressor"], arr["lbs_weights"],
                   arr["faces_tensor"], parents=parents,
                   J_regressor_extra=None if extra is None else extra.cpu().numpy(), **kwargs)

    @property
    def num_betas(self) -> int:
        return self.shapedirs.shape[-1]

    def rest_joints(self, betas: torch.Tensor) -> torch.Tensor:
        return torch.einsum("jv,bvc->bjc", self.J_regressor, self._shaped(betas))

    def _shaped(self, betas: torch.Tensor) -> torch.Tensor:
        n = min(betas.shape[-1], self.num_betas)
        return self.v_template + torch.einsum("vcn,bn->bvc", self.shapedirs[..., :n], betas[..., :n])

    def forward(self, betas: torch.Tensor, body_pose: torch.Tensor, global_orient: torch.Tensor,
                transl: torch.Tensor | None = None) -> SmplOutput:
        """betas (B,N); body_pose (B,23,3,3); global_orient (B,3,3) or (B,1,3,3); transl (B,3)."""
        B = betas.shape[0]
        rot = torch.cat([global_orient.reshape(B, 1, 3, 3), body_pose.reshape(B, 23, 3, 3)], dim=1)
        rot = rot.to(self.v_template.dtype)
        betas = betas.to(self.v_template.dtype)
        v_shaped = self._shaped(betas)
        J = torch.einsum("jv,bvc->bjc", self.J_regressor, v_shaped)
        eye = torch.eye(3, dtype=rot.dtype, device=rot.device)
        pose_feature = (rot[:, 1:] - eye).reshape(B, -1)
        v_posed = v_shaped + torch.einsum("vcp,bp->bvc", self.posedirs, pose_feature)

        G, P = self._chain(rot, J)
        # Skinning transform of joint j: x -> G_j x + (P_j - G_j J_j).
        offsets = P - torch.einsum("bjik,bjk->bji", G, J)
        A = torch.einsum("vj,bjik->bvik", self.lbs_weights, G)
        a = torch.einsum("vj,bji->bvi", self.lbs_weights, offsets)
        vertices = torch.einsum("bvik,bvk->bvi", A, v_posed) + a
        joints = torch.cat([P, vertices[:, self.extra_vertex_ids]], dim=1)
        extra = None
        if self.J_regressor_extra is not None:
            extra = torch.einsum("kv,bvc->bkc", self.J_regressor_extra, vertices)
        if transl is not None:
            shift = transl.to(vertices.dtype).reshape(B, 1, 3)
            vertices, joints = vertices + shift, joints + shift
            extra = None if extra is None else extra + shift
        return SmplOutput(vertices, joints, J, G, extra)

    def _chain(self, rot: torch.Tensor, J: torch.Tensor):
        G = [rot[:, 0]]
        P = [J[:, 0]]
        for j in range(1, len(self.parents)):
            p = self.parents[j]
            G.append(G[p] @ rot[:, j])
            P.append(P[p] + torch.einsum("bik,bk->bi", G[p], J[:, j] - J[:, p]))
        return torch.stack(G, 1), torch.stack(P, 1)

    def regress(self, vertices: torch.Tensor, regressor: np.ndarray | torch.Tensor) -> torch.Tensor:
        """Joints from any (K,V) regressor (e.g. TRAM's J_regressor_h36m.npy for evaluation)."""
        reg = torch.as_tensor(np.asarray(regressor), dtype=vertices.dtype, device=vertices.device)
        if reg.shape[-1] != vertices.shape[1]:
            raise SmplModelError(f"regressor has {reg.shape[-1]} columns, the model has {vertices.shape[1]} vertices")
        return torch.einsum("kv,bvc->bkc", reg, vertices)
