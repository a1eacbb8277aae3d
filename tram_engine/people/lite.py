"""Lite people backend: BlazePose GHUM "full" through mediapipe's bundled weights (offline).

mediapipe is installed without its dependencies (no opencv-contrib, no jax): pose needs only
numpy, OpenCV, protobuf, absl, attrs, flatbuffers and matplotlib. Video mode tracks the one
person from frame to frame; the segmentation output gives the person mask for the camera stage.
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np

from ..progress import NullReporter
from .base import PeopleTrack

MASK_WIDTH = 640               # masks are written at most this wide
MIN_PERSON_HEIGHT_FRACTION = 0.08


def _pose_solution():
    # Keep mediapipe from importing optional heavy packages it does not need for pose.
    for optional in ("jax", "sounddevice", "sentencepiece"):
        sys.modules.setdefault(optional, None)
    try:
        import mediapipe as mp
    except ImportError as exc:
        raise RuntimeError("the lite people backend needs mediapipe 0.10.21 (scripts/setup.sh installs it): "
                           f"{exc}") from exc
    return mp.solutions.pose


def detect_people(frames, mask_dir: str | Path, image_size: tuple, start: int = 0, reporter=None,
                  total: int = 0) -> PeopleTrack:
    """frames: iterable of BGR images (source resolution); writes masks to mask_dir/<index>.png."""
    reporter = reporter or NullReporter()
    pose_module = _pose_solution()
    W, H = image_size
    mask_dir = Path(mask_dir)
    mask_dir.mkdir(parents=True, exist_ok=True)
    mask_scale = min(1.0, MASK_WIDTH / W)
    mask_size = (max(1, int(round(W * mask_scale))), max(1, int(round(H * mask_scale))))
    detected, landmarks, world, boxes = [], [], [], []
    with pose_module.Pose(static_image_mode=False, model_complexity=1, enable_segmentation=True,
                          smooth_landmarks=True, smooth_segmentation=True, min_detection_confidence=0.5,
                          min_tracking_confidence=0.5) as pose:
        for k, img in enumerate(frames):
            index = start + k
            out = pose.process(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
            lm = np.zeros((33, 3))
            wl = np.zeros((33, 3))
            box = np.zeros(4)
            found = out.pose_landmarks is not None and out.pose_world_landmarks is not None
            mask = np.zeros((mask_size[1], mask_size[0]), np.uint8)
            if found:
                lm = np.array([(p.x * W, p.y * H, p.visibility) for p in out.pose_landmarks.landmark])
                wl = np.array([(p.x, p.y, p.z) for p in out.pose_world_landmarks.landmark])
                seen = lm[:, 2] > 0.3
                pts = lm[seen, :2] if seen.sum() >= 4 else lm[:, :2]
                box = np.array([pts[:, 0].min(), pts[:, 1].min(), pts[:, 0].max(), pts[:, 1].max()])
                if out.segmentation_mask is not None:
                    seg = cv2.resize(out.segmentation_mask, mask_size, interpolation=cv2.INTER_LINEAR)
                    mask = (seg > 0.5).astype(np.uint8) * 255
                if (box[3] - box[1]) < MIN_PERSON_HEIGHT_FRACTION * H:
                    found = False  # too small to fit a body to; the mask still hides it from the camera
            cv2.imwrite(str(mask_dir / f"{index:06d}.png"), mask)
            detected.append(found)
            landmarks.append(lm if found else np.zeros((33, 3)))
            world.append(wl if found else np.zeros((33, 3)))
            boxes.append(box if found else np.zeros(4))
            if k % 10 == 0:
                reporter.progress("people", k + 1, total or k + 1, "BlazePose")
    if not detected:
        raise ValueError("no frames to look for people in")
    reporter.progress("people", len(detected), total or len(detected), "BlazePose")
    return PeopleTrack(0, start, np.array(detected), np.array(landmarks), np.array(world), np.array(boxes),
                       (int(W), int(H)), str(mask_dir))
