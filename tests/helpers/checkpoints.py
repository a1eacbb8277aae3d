"""Checkpoints with the official key layout and shapes, built from ../shared/docs/checkpoints/.

Full-size files would be gigabytes (VIMO is 692M parameters), so each tensor is a small random
storage expanded to the official shape: torch.save keeps the shape and strides and stores only the
small storage, and torch.load gives back a tensor of the official shape.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

MANIFESTS = Path(__file__).resolve().parents[2].parent / "shared" / "docs" / "checkpoints"
_DTYPES = {"float32": torch.float32, "int64": torch.int64, "bool": torch.bool,
           "int32": torch.int32, "float64": torch.float64, "uint8": torch.uint8}


def manifest(model: str) -> dict:
    path = MANIFESTS / f"{model}_state_dict.json"
    if not path.is_file():
        pytest.skip(f"checkpoint manifest not available: {path}")
    return json.loads(path.read_text())


def cheap_tensor(shape, dtype: torch.dtype, generator: torch.Generator) -> torch.Tensor:
    shape = tuple(shape)
    if dtype.is_floating_point:
        base = torch.randn(7, generator=generator, dtype=dtype)
    elif dtype == torch.bool:
        base = torch.ones(7, dtype=torch.bool)
    else:
        base = torch.randint(0, 3, (7,), generator=generator, dtype=dtype)
    if not shape:
        return base[0].clone()
    # one random value per slice along the last axis, repeated over the others: 0-stride views
    last = torch.randn(shape[-1], generator=generator).to(dtype) if dtype.is_floating_point else \
        base.repeat((shape[-1] + 6) // 7)[: shape[-1]].clone()
    return last.expand(shape)


def state_dict_from_manifest(model: str, stored: bool = True, seed: int = 0) -> dict[str, torch.Tensor]:
    """Every key of the manifest; with `stored`, names and shapes as the released file holds them."""
    generator = torch.Generator().manual_seed(seed)
    state = {}
    for key in manifest(model)["keys"]:
        name = key.get("stored_name", key["name"]) if stored else key["name"]
        shape = key.get("stored_shape", key["shape"]) if stored else key["shape"]
        state[name] = cheap_tensor(shape, _DTYPES.get(key["dtype"], torch.float32), generator)
    return state


def write_checkpoint(path: Path, state: dict, entry: str | None) -> Path:
    torch.save({entry: state, "epoch": 3} if entry else state, path)
    return path
