"""The torch SMPL layer against an independent per-vertex numpy skinning and known identities."""

import numpy as np
import pytest
import torch

from helpers.synthetic import synthetic_smpl_arrays, write_smpl_pkl
from tram_engine.body.smpl_model import SmplModelError, load_smpl_model
from tram_engine.body.smpl_torch import SMPLLayer
from tram_engine.geometry import axis_angle_to_matrix
from tram_engine.skeleton import SMPL_PARENTS


def reference_smpl(arrays, betas, rotations, transl):
    """Textbook SMPL with 4x4 transforms, one vertex at a time (no shared code with the layer)."""
    v = arrays["v_template"] + arrays["shapedirs"] @ betas
    J = arrays["J_regressor"] @ v
    feature = np.concatenate([(rotations[j] - np.eye(3)).ravel() for j in range(1, 24)])
    v = v + arrays["posedirs"] @ feature
    world = []
    for j in range(24):
        local = np.eye(4)
        local[:3, :3] = rotations[j]
        local[:3, 3] = J[j] - (J[SMPL_PARENTS[j]] if j else 0)
        world.append(local if j == 0 else world[SMPL_PARENTS[j]] @ local)
    skin = []
    for j in range(24):
        rest = np.eye(4)
        rest[:3, 3] = -J[j]
        skin.append(world[j] @ rest)
    out = np.empty_like(v)
    for i in range(len(v)):
        T = sum(arrays["weights"][i, j] * skin[j] for j in range(24))
        out[i] = (T @ np.append(v[i], 1.0))[:3] + transl
    joints = np.array([w[:3, 3] for w in world]) + transl
    return out, joints


@pytest.fixture
def model(rng, tmp_path):
    arrays = synthetic_smpl_arrays(rng)
    return arrays, write_smpl_pkl(tmp_path / "SMPL_NEUTRAL.pkl", arrays)


def _random_pose(rng, n):
    return axis_angle_to_matrix(rng.normal(scale=0.6, size=(n, 24, 3)))


def test_skinning_matches_the_reference(model, rng):
    arrays, path = model
    layer = SMPLLayer.from_file(path, dtype=torch.float64)
    betas = rng.normal(size=(3, 10))
    rot = _random_pose(rng, 3)
    transl = rng.normal(size=(3, 3))
    out = layer(torch.tensor(betas), torch.tensor(rot[:, 1:]), torch.tensor(rot[:, 0]), torch.tensor(transl))
    for b in range(3):
        verts, joints = reference_smpl(arrays, betas[b], rot[b], transl[b])
        np.testing.assert_allclose(out.vertices[b].numpy(), verts, atol=1e-10)
        np.testing.assert_allclose(out.joints[b].numpy(), joints, atol=1e-10)
    assert out.joints.shape == (3, 24, 3)   # 120-vertex test model: no vertex-selected extras


def test_zero_pose_gives_the_template_and_root_rotation_rotates_everything(model, rng):
    arrays, path = model
    layer = SMPLLayer.from_file(path, dtype=torch.float64)
    eye = torch.eye(3, dtype=torch.float64).expand(1, 24, 3, 3)
    out = layer(torch.zeros(1, 10, dtype=torch.float64), eye[:, 1:], eye[:, 0])
    np.testing.assert_allclose(out.vertices[0].numpy(), arrays["v_template"], atol=1e-12)
    np.testing.assert_allclose(out.joints[0].numpy(), arrays["J_regressor"] @ arrays["v_template"], atol=1e-12)

    R = axis_angle_to_matrix(np.array([0.3, -1.1, 0.7]))
    betas = torch.tensor(rng.normal(size=(1, 10)))
    turned = layer(betas, eye[:, 1:], torch.tensor(R)[None])
    still = layer(betas, eye[:, 1:], eye[:, 0])
    J0 = still.rest_joints[0, 0].numpy()
    expected = (still.vertices[0].numpy() - J0) @ R.T + J0
    np.testing.assert_allclose(turned.vertices[0].numpy(), expected, atol=1e-12)


def test_float32_agrees_with_float64(model, rng):
    _, path = model
    rot = torch.tensor(_random_pose(rng, 2))
    betas = torch.tensor(rng.normal(size=(2, 10)))
    a = SMPLLayer.from_file(path, dtype=torch.float64)(betas, rot[:, 1:], rot[:, 0]).vertices
    b = SMPLLayer.from_file(path)(betas.float(), rot[:, 1:].float(), rot[:, 0].float()).vertices
    assert b.dtype == torch.float32
    np.testing.assert_allclose(b.double().numpy(), a.numpy(), atol=1e-5)


def test_vertex_selected_and_regressed_extra_joints(rng, tmp_path):
    arrays = synthetic_smpl_arrays(rng)
    extra = rng.uniform(size=(9, len(arrays["v_template"])))
    np.save(tmp_path / "J_regressor_extra.npy", extra)
    path = write_smpl_pkl(tmp_path / "m.pkl", arrays)
    layer = SMPLLayer.from_file(path, J_regressor_extra=tmp_path / "J_regressor_extra.npy", dtype=torch.float64,
                                extra_joint_vertices=(5, 17, 99))
    rot = torch.tensor(_random_pose(rng, 1))
    out = layer(torch.zeros(1, 10, dtype=torch.float64), rot[:, 1:], rot[:, 0])
    assert out.joints.shape == (1, 27, 3)
    np.testing.assert_allclose(out.joints[0, 24:].numpy(), out.vertices[0, [5, 17, 99]].numpy())
    np.testing.assert_allclose(out.extra_regressed[0].numpy(), extra @ out.vertices[0].numpy(), atol=1e-12)
    with pytest.raises(SmplModelError, match="columns"):
        layer.regress(out.vertices, np.ones((17, 6890)))


def test_the_vimo_checkpoints_smpl_buffers_give_the_same_body(model, rng):
    arrays, path = model
    data = load_smpl_model(path)
    V = len(data.v_template)
    # the layout smplx saves: posedirs (207, V*3), faces_tensor, lbs_weights
    state = {"smpl.v_template": torch.tensor(data.v_template), "smpl.shapedirs": torch.tensor(data.shapedirs),
             "smpl.posedirs": torch.tensor(data.posedirs.reshape(V * 3, 207).T.copy()),
             "smpl.J_regressor": torch.tensor(data.J_regressor), "smpl.lbs_weights": torch.tensor(data.weights),
             "smpl.faces_tensor": torch.tensor(data.faces), "smpl.parents": torch.tensor(SMPL_PARENTS)}
    a = SMPLLayer.from_vimo_state(state, dtype=torch.float64)
    b = SMPLLayer.from_model(data, dtype=torch.float64)
    rot = torch.tensor(_random_pose(rng, 2))
    betas = torch.tensor(rng.normal(size=(2, 10)))
    np.testing.assert_allclose(a(betas, rot[:, 1:], rot[:, 0]).vertices.numpy(),
                               b(betas, rot[:, 1:], rot[:, 0]).vertices.numpy(), atol=1e-12)
    del state["smpl.posedirs"]
    with pytest.raises(SmplModelError, match="smpl.posedirs"):
        SMPLLayer.from_vimo_state(state, source="ckpt.pth")


def test_a_wrong_file_is_a_clear_error(tmp_path):
    bad = tmp_path / "SMPL_NEUTRAL.pkl"
    bad.write_bytes(b"not a pickle at all")
    with pytest.raises(SmplModelError, match="SMPL_NEUTRAL.pkl"):
        SMPLLayer.from_file(bad)
