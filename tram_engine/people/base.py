"""What the people stage hands on: one track per person, per frame, with frames without a
detection marked (never invented)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

BLAZEPOSE_NAMES = (
    "nose", "left_eye_inner", "left_eye", "left_eye_outer", "right_eye_inner", "right_eye", "right_eye_outer",
    "left_ear", "right_ear", "mouth_left", "mouth_right", "left_shoulder", "right_shoulder", "left_elbow",
    "right_elbow", "left_wrist", "right_wrist", "left_pinky", "right_pinky", "left_index", "right_index",
    "left_thumb", "right_thumb", "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
    "left_heel", "right_heel", "left_foot_index", "right_foot_index",
)


@dataclass
class PeopleTrack:
    """Frames [start, start + F) of the video; landmark arrays are zero where detected is False."""

    track_id: int
    start: int
    detected: np.ndarray         # (F,) bool
    landmarks: np.ndarray        # (F,33,3): u, v in source pixels, visibility 0..1
    world_landmarks: np.ndarray  # (F,33,3) metres, hip-centred, camera-aligned axes (x right, y down, z forward)
    boxes: np.ndarray            # (F,4) x1, y1, x2, y2 in source pixels
    image_size: tuple            # (W, H) source pixels
    mask_dir: str = ""           # one PNG per frame (<index>.png, non-zero = person), at mask resolution

    @property
    def num_frames(self) -> int:
        return len(self.detected)

    def mask(self, frame: int) -> np.ndarray | None:
        import cv2

        path = Path(self.mask_dir) / f"{frame:06d}.png"
        if not path.is_file():
            return None
        return cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)

    def save(self, path: str | Path) -> None:
        np.savez(path, track_id=self.track_id, start=self.start, detected=self.detected, landmarks=self.landmarks,
                 world_landmarks=self.world_landmarks, boxes=self.boxes, image_size=np.array(self.image_size),
                 mask_dir=np.array(self.mask_dir))

    @classmethod
    def load(cls, path: str | Path) -> "PeopleTrack":
        with np.load(path, allow_pickle=False) as z:
            return cls(int(z["track_id"]), int(z["start"]), z["detected"], z["landmarks"], z["world_landmarks"],
                       z["boxes"], tuple(int(v) for v in z["image_size"]), str(z["mask_dir"]))
