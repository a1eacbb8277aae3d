"""Depth models by name, each from its file in the models folder (see tram_engine.models)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from .base import DepthBackend


@dataclass(frozen=True)
class DepthModel:
    name: str
    filename: str
    source: str
    summary: str


DEPTH_MODELS = {
    "zoedepth": DepthModel("zoedepth", "ZoeD_M12_N.pt", "ZoeDepth release v1.0 (ZoeD_M12_N.pt), MIT",
                           "ZoeD_N, as TRAM: indoor (NYU), up to 10 m"),
    "depth-anything-indoor": DepthModel(
        "depth-anything-indoor", "depth_anything_v2_metric_hypersim_vits.pth",
        "Hugging Face depth-anything/Depth-Anything-V2-Metric-Hypersim-Small, Apache-2.0",
        "Depth Anything V2 metric small, indoor (Hypersim), up to 20 m; about 4x faster than ZoeD_N on CPU"),
    "depth-anything-outdoor": DepthModel(
        "depth-anything-outdoor", "depth_anything_v2_metric_vkitti_vits.pth",
        "Hugging Face depth-anything/Depth-Anything-V2-Metric-VKITTI-Small, Apache-2.0",
        "Depth Anything V2 metric small, outdoor (Virtual KITTI), up to 80 m"),
}


def open_depth_backend(name: str, models_dir: str | Path, device: str = "cpu", bf16: bool = False) -> DepthBackend:
    """The named model loaded from models_dir; errors name the model, the file and where to get it."""
    if name not in DEPTH_MODELS:
        raise ValueError(f"unknown depth model {name!r} (available: {', '.join(DEPTH_MODELS)})")
    spec = DEPTH_MODELS[name]
    path = Path(models_dir) / spec.filename
    if not path.is_file():
        raise ValueError(f"depth model {name} needs {spec.filename} at {path} ({spec.source})")
    if name == "zoedepth":
        from .zoedepth import ZoeDepthBackend

        return ZoeDepthBackend.from_checkpoint(path, device=device, bf16=bf16)
    from .depth_anything import DepthAnythingBackend

    variant = "hypersim" if name == "depth-anything-indoor" else "vkitti"
    return DepthAnythingBackend.from_checkpoint(path, variant=variant, device=device, bf16=bf16)
