"""The paper's camera backend: masked DROID-SLAM in plain PyTorch (CPU, CUDA, MPS).

Registers the "droid" checkpoint (`tram models check droid.pth --model droid`). The released file
is a flat state_dict saved from DataParallel: TRAM's loader drops every "module." and keeps the
first 2 output rows of the delta and weight heads, then loads strictly. We do the same; a stored
row count below 2 is left as it is, so the check names it as mis-shaped.
"""

from __future__ import annotations

from ...models.checkpoint import CheckpointSpec, register_checkpoint, state_dict_entry

TRIMMED = ("update.weight.2.weight", "update.weight.2.bias", "update.delta.2.weight", "update.delta.2.bias")


def prepare_droid_state(obj: object, source: str = "droid checkpoint") -> dict:
    state = state_dict_entry(obj, None, source)
    # the official loader replaces the substring anywhere in the key, not only at the start
    state = {k.replace("module.", ""): v for k, v in state.items()}
    for key in TRIMMED:
        v = state.get(key)
        if v is not None and getattr(v, "ndim", 0) >= 1 and v.shape[0] >= 2:
            state[key] = v[:2]
    return state


def _build():
    from .net import DroidNet

    return DroidNet()


@register_checkpoint("droid")
def droid_checkpoint() -> CheckpointSpec:
    return CheckpointSpec(name="droid", build=_build, prepare=prepare_droid_state,
                          description="DROID-SLAM DroidNet (droid.pth), as TRAM loads it")
