"""A PoseLandmarker `.task` bundle made from the two BlazePose tflites inside the mediapipe wheel.

No bundle ships with the wheel and the published one is a download; the wheel's detector and
"full" landmark model are the same networks. The Tasks API refuses a float model without image
normalisation metadata, so mediapipe's own metadata writer adds it (detector input [-1, 1],
landmark input [0, 1]). Built once into the cache folder, keyed by the tflites' checksum.
"""

from __future__ import annotations

import hashlib
import os
import sys
import zipfile
from pathlib import Path

DETECTOR_OUTPUTS = 2     # boxes, scores
LANDMARK_OUTPUTS = 5     # landmarks, presence, segmentation, heatmap, world landmarks


def import_mediapipe():
    # Keep mediapipe from importing optional heavy packages it does not need for pose, for the import
    # only: a None left in sys.modules breaks every later library that looks for them (scipy.ndimage
    # asks whether an array is jax's, and failed inside VIMO's crop after the people stage).
    blocked = [name for name in ("jax", "sounddevice", "sentencepiece") if name not in sys.modules]
    for name in blocked:
        sys.modules[name] = None
    try:
        import mediapipe as mp
    except ImportError as exc:
        raise RuntimeError("the lite people backend needs mediapipe 0.10.21 (scripts/setup.sh installs it): "
                           f"{exc}") from exc
    finally:
        for name in blocked:
            if sys.modules.get(name, 0) is None:
                del sys.modules[name]
    return mp


def wheel_models() -> tuple[Path, Path]:
    mp = import_mediapipe()
    root = Path(mp.__file__).resolve().parent / "modules"
    detector = root / "pose_detection" / "pose_detection.tflite"
    landmarks = root / "pose_landmark" / "pose_landmark_full.tflite"
    for path in (detector, landmarks):
        if not path.is_file():
            raise RuntimeError(f"the mediapipe wheel has no {path.name} (expected at {path}); "
                               "reinstall mediapipe 0.10.21 with scripts/setup.sh")
    return detector, landmarks


def default_cache_dir() -> Path:
    cache = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(cache) / "tram"


def _with_image_metadata(model: bytes, mean: float, std: float, outputs: int) -> bytes:
    from mediapipe.tasks.python.metadata.metadata_writers import metadata_writer

    writer = metadata_writer.MetadataWriter.create(bytearray(model))
    writer.add_general_info("blazepose", "BlazePose from the mediapipe wheel")
    writer.add_image_input(norm_mean=[mean], norm_std=[std])
    for k in range(outputs):
        writer.add_feature_output(name=f"output_{k}")
    return bytes(writer.populate()[0])


def build_bundle(detector: Path, landmarks: Path, out: Path) -> Path:
    """Writes the .task zip (atomically: a half-written bundle is never left under its name)."""
    det = _with_image_metadata(Path(detector).read_bytes(), 127.5, 127.5, DETECTOR_OUTPUTS)
    lmk = _with_image_metadata(Path(landmarks).read_bytes(), 0.0, 255.0, LANDMARK_OUTPUTS)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f"{out.name}.{os.getpid()}.tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_STORED) as z:
        z.writestr("pose_detector.tflite", det)
        z.writestr("pose_landmarks_detector.tflite", lmk)
    os.replace(tmp, out)
    return out


def pose_bundle(cache_dir: str | Path | None = None) -> Path:
    """The bundle for this mediapipe install, built on first use."""
    detector, landmarks = wheel_models()
    digest = hashlib.sha256(detector.read_bytes() + landmarks.read_bytes()).hexdigest()[:16]
    out = Path(cache_dir or default_cache_dir()) / f"pose_landmarker_full_{digest}.task"
    if not out.is_file():
        build_bundle(detector, landmarks, out)
    return out
