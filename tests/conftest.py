import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT.parent / "shared" / "data"
sys.path.insert(0, str(ROOT / "tests"))

# The tests run the models scripts/setup.sh installed where `tram` looks for them (the person
# finder among them), so they test what a user runs; a test that needs a folder without them
# passes its own. Computed before the cache is moved below.
os.environ.setdefault("TRAM_MODELS_DIR", os.path.join(
    os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "tram", "models"))
# bpy writes user files; keep them in the project even when tests run outside setup.sh.
os.environ.setdefault("BLENDER_USER_RESOURCES", str(ROOT / ".cache" / "blender"))
os.environ.setdefault("XDG_CACHE_HOME", str(ROOT / ".cache" / "xdg"))


def shared_data(*parts: str) -> Path:
    """A path in ../shared/data; the test is skipped with a clear message when it is absent."""
    path = SHARED_DATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"shared data not available: {path}")
    return path


def rendered(scene, with_inputs: bool = False):
    """A bench scene's ground truth, rendered once per machine and cached (skipped without the AMASS
    sample that drives it); with_inputs: (gt, video frames, person masks)."""
    from tram_engine.bench import _frames, _masks, _scene

    shared_data("human_motion", "amass_sample_human_body_prior", "amass_sample.npz")
    gt = _scene(scene)
    return (gt, _frames(gt.video), _masks(gt)) if with_inputs else gt


@pytest.fixture
def rng():
    import numpy as np

    return np.random.default_rng(1234)


@pytest.fixture(scope="module")
def one_torch_thread():
    """Small tensors on shared cores: a second OpenMP thread mostly spins and waits."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
