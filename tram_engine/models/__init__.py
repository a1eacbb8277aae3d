"""The model registry: every file each backend needs, where it goes, and whether it is there."""

from .registry import MODEL_FILES, ModelFile, default_models_dir, model_status

__all__ = ["MODEL_FILES", "ModelFile", "default_models_dir", "model_status"]
