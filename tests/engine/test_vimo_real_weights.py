"""VIMO with the released weights on a real video: runs only where the user has the files.

Put `vimo_checkpoint.pth.tar` (and optionally `smpl/SMPL_NEUTRAL.pkl`) in the models folder
(`tram models` shows where) and run this file. Nothing here can pass on random weights: the body
VIMO finds must land on the person that BlazePose sees, joint by joint.
"""

import numpy as np
import pytest
import torch

from conftest import shared_data
from tram_engine.models import default_models_dir

FRAMES = 48
# SMPL joint -> BlazePose landmark for the limbs both models see directly
PAIRS = {1: 23, 2: 24, 4: 25, 5: 26, 7: 27, 8: 28, 16: 11, 17: 12, 18: 13, 19: 14, 20: 15, 21: 16}


def test_released_vimo_lands_on_the_person(tmp_path):
    from tram_engine.body.paper import estimate_body, load_models, resolve_device
    from tram_engine.people.lite import detect_people
    from tram_engine.skeleton import forward_kinematics
    from tram_engine.video import open_frames

    checkpoint = default_models_dir() / "vimo_checkpoint.pth.tar"
    if not checkpoint.is_file():
        pytest.skip(f"the released VIMO checkpoint is not installed ({checkpoint})")
    video = open_frames(shared_data("videos_people", "gvhmr_tennis.mp4"))
    people = detect_people((img for _, img in video.frames(0, FRAMES)), tmp_path,
                           (video.width, video.height), total=FRAMES, fps=video.fps).tracks[0]
    W, H = video.width, video.height
    K = np.array([max(W, H), max(W, H), W / 2, H / 2], dtype=float)   # TRAM's default intrinsics
    model, smpl = load_models(checkpoint, default_models_dir() / "smpl" / "SMPL_NEUTRAL.pkl", resolve_device("auto"))
    body = estimate_body(video.frames(0, FRAMES), people, K, model, smpl, precision="fp32")
    joints = forward_kinematics(body.rest_joints, body.rotmats_cam, body.transl_cam)[0]
    uv = K[:2] * joints[..., :2] / joints[..., 2:] + K[2:]
    rows = body.frames - people.start
    seen = people.landmarks[rows][:, list(PAIRS.values())]
    error = np.linalg.norm(uv[:, list(PAIRS)] - seen[..., :2], axis=-1)
    box_height = (people.boxes[rows, 3] - people.boxes[rows, 1])[:, None]
    trusted = seen[..., 2] > 0.8
    # SMPL and BlazePose place hips and shoulders a few centimetres apart, hence 8% and not less
    assert np.median((error / box_height)[trusted]) < 0.08
    assert torch.isfinite(torch.from_numpy(body.transl_cam)).all() and (body.transl_cam[:, 2] > 0).all()
