"""VIMO, TRAM's body model, in plain PyTorch; loads the released `vimo_checkpoint.pth.tar`."""

from __future__ import annotations

from pathlib import Path

import torch

from ...models.checkpoint import (CheckpointError, CheckpointSpec, load_module, read_checkpoint, register_checkpoint,
                                  state_dict_entry)
from .model import PAPER, TINY, VIMO, VimoConfig, rot6d_to_matrix
from .windows import run_cached, run_naive, window_schedule

# TRAM loads ckpt["model"] with strict=False; these entries are safe to drop (tram-facts.md §3.9).
IGNORED_PREFIXES = ("smpl.", "initialized")


def _prepare(obj) -> dict:
    return state_dict_entry(obj, "model", "VIMO checkpoint")


@register_checkpoint("vimo")
def vimo_spec(config: VimoConfig = PAPER) -> CheckpointSpec:
    return CheckpointSpec("vimo", lambda: VIMO(config), _prepare, IGNORED_PREFIXES,
                          "TRAM VIMO (HMR2.0 ViT-H + temporal transformers)")


def load_vimo(path: str | Path, device: str | torch.device = "cpu", config: VimoConfig | None = None):
    """(model in eval mode, the checkpoint's state_dict) for a released VIMO checkpoint file.

    The released file holds the paper configuration; files we write for tests and experiments may
    carry a `tram_config` entry (VimoConfig fields) for other sizes.
    """
    obj = read_checkpoint(path)
    if config is None:
        config = config_from_checkpoint(obj, str(path))
    return load_module(lambda: VIMO(config), vimo_spec(config), obj, str(path), device), _prepare(obj)


def config_from_checkpoint(obj, source: str) -> VimoConfig:
    fields = obj.get("tram_config") if isinstance(obj, dict) else None
    if fields is None:
        return PAPER
    try:
        fields = dict(fields)
        fields["image_size"] = tuple(fields.get("image_size", PAPER.image_size))
        return VimoConfig(**fields)
    except TypeError as exc:
        raise CheckpointError(f"{source}: tram_config does not describe a VIMO model ({exc})") from exc


__all__ = ["PAPER", "TINY", "VIMO", "VimoConfig", "config_from_checkpoint", "load_vimo", "rot6d_to_matrix",
           "run_cached", "run_naive", "vimo_spec", "window_schedule"]
