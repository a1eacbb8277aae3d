"""Model files by backend. Paths are relative to the models folder:
--models DIR, else $TRAM_MODELS_DIR, else $XDG_CACHE_HOME/tram/models (~/.cache/tram/models)."""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class ModelFile:
    backend: str          # "lite" or "paper"
    stage: str            # people, camera, scale, body
    name: str
    relpath: str
    sha256: str | None    # None where the official release publishes no checksum
    source: str           # where a user gets it
    required: bool = True


MODEL_FILES = (
    ModelFile("paper", "body", "vimo", "vimo_checkpoint.pth.tar", None,
              "TRAM release (data/pretrain/vimo_checkpoint.pth.tar), downloaded by the user"),
    ModelFile("paper", "camera", "droid", "droid.pth", None,
              "TRAM release (data/pretrain/droid.pth), downloaded by the user"),
    ModelFile("paper", "scale", "zoedepth_n", "ZoeD_M12_N.pt", None,
              "ZoeDepth release v1.0 (ZoeD_M12_N.pt), downloaded by the user"),
    ModelFile("paper", "body", "smpl_neutral", "smpl/SMPL_NEUTRAL.pkl", None,
              "SMPL website (registration required); also enables the SMPL mesh in Blender. Optional: "
              "without it VIMO's checkpoint supplies the SMPL buffers", required=False),
    ModelFile("paper", "scale", "depth_anything_indoor",
              "depth_anything_v2_metric_hypersim_vits.pth", None,
              "Hugging Face depth-anything/Depth-Anything-V2-Metric-Hypersim-Small, Apache-2.0 "
              "(--depth-model depth-anything-indoor)", required=False),
    ModelFile("paper", "scale", "depth_anything_outdoor",
              "depth_anything_v2_metric_vkitti_vits.pth", None,
              "Hugging Face depth-anything/Depth-Anything-V2-Metric-VKITTI-Small, Apache-2.0 "
              "(--depth-model depth-anything-outdoor)", required=False),
    # TRAM's people stage (--people-backend paper), as TRAM downloads them
    ModelFile("paper", "people", "vitdet", "model_final_f05665.pkl", None,
              "detectron2 ViTDet COCO zoo: https://dl.fbaipublicfiles.com/detectron2/ViTDet/COCO/"
              "cascade_mask_rcnn_vitdet_h/f328730692/model_final_f05665.pkl"),
    ModelFile("paper", "people", "sam", "sam_vit_h_4b8939.pth", None,
              "Segment Anything ViT-H: https://dl.fbaipublicfiles.com/segment_anything/sam_vit_h_4b8939.pth"),
    ModelFile("paper", "people", "deva", "DEVA-propagation.pth", None,
              "DEVA release v1.0: https://github.com/hkchengrex/Tracking-Anything-with-DEVA/releases/download/"
              "v1.0/DEVA-propagation.pth"),
)


def default_models_dir() -> Path:
    env = os.environ.get("TRAM_MODELS_DIR")
    if env:
        return Path(env)
    cache = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(cache) / "tram" / "models"


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def model_status(models_dir: str | Path | None = None, verify: bool = True) -> list[dict]:
    root = Path(models_dir) if models_dir else default_models_dir()
    rows = []
    for spec in MODEL_FILES:
        path = root / spec.relpath
        present = path.is_file()
        row = {"backend": spec.backend, "stage": spec.stage, "name": spec.name, "path": str(path),
               "present": present, "required": spec.required, "sha256_expected": spec.sha256, "source": spec.source}
        if present and verify:
            actual = _sha256(path)
            row["sha256"] = actual
            row["checksum_ok"] = None if spec.sha256 is None else actual == spec.sha256
        rows.append(row)
    return rows
