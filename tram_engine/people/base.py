"""What the people stage hands on: one track per person (a track id is one person for the whole
take), per frame, with frames without a detection marked (never invented).

people.npz layout (save_people / load_people): `meta` (JSON bytes: start, num_frames, image_size,
mask_dir, stats, and per track its track_id, start and mask_dir) and per track k (most
prominent first) `t<k>_detected` (F,), `t<k>_landmarks` (F,33,3), `t<k>_world_landmarks`
(F,33,3), `t<k>_boxes` (F,4), `t<k>_mask_label` (F,). Frame i of a track is video frame start + i.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

BLAZEPOSE_NAMES = (
    "nose", "left_eye_inner", "left_eye", "left_eye_outer", "right_eye_inner", "right_eye", "right_eye_outer",
    "left_ear", "right_ear", "mouth_left", "mouth_right", "left_shoulder", "right_shoulder", "left_elbow",
    "right_elbow", "left_wrist", "right_wrist", "left_pinky", "right_pinky", "left_index", "right_index",
    "left_thumb", "right_thumb", "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
    "left_heel", "right_heel", "left_foot_index", "right_foot_index",
)


def _read_mask(folder: str, frame: int) -> np.ndarray | None:
    import cv2

    path = Path(folder) / f"{frame:06d}.png"
    if not path.is_file():
        return None
    # Unchanged, not grey: label maps may be 16-bit (TRAM's tracker can create more than 255 objects).
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    return image if image is None or image.ndim == 2 else image[..., 0]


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
    mask_dir: str = ""           # one PNG per frame (<index>.png), at mask resolution
    mask_label: np.ndarray | None = None   # (F,) this person's value in the PNGs; None: any non-zero pixel

    @property
    def num_frames(self) -> int:
        return len(self.detected)

    @property
    def prominence(self) -> float:
        """Size x time in view: the sum over detected frames of the box height (in image heights)."""
        h = self.boxes[self.detected, 3] - self.boxes[self.detected, 1]
        return float(h.sum() / max(self.image_size[1], 1))

    def mask(self, frame: int) -> np.ndarray | None:
        """This person's mask (255 = person) for a video frame, or None where none was written."""
        image = _read_mask(self.mask_dir, frame)
        if image is None or self.mask_label is None:
            return image
        i = frame - self.start
        label = int(self.mask_label[i]) if 0 <= i < len(self.mask_label) else 0
        return np.where((image == label) & (label > 0), 255, 0).astype(np.uint8)

    def arrays(self) -> dict:
        label = self.mask_label if self.mask_label is not None else np.full(self.num_frames, -1)
        return {"detected": self.detected, "landmarks": self.landmarks, "world_landmarks": self.world_landmarks,
                "boxes": self.boxes, "mask_label": label}


@dataclass
class People:
    """Every person the stage kept, most prominent first, and the camera's mask of all of them."""

    tracks: list
    start: int
    num_frames: int
    image_size: tuple
    mask_dir: str = ""           # union of every person's mask, dilated: <index>.png, 255 = person
    stats: dict = field(default_factory=dict)

    def mask(self, frame: int) -> np.ndarray | None:
        return _read_mask(self.mask_dir, frame)

    def __iter__(self):
        return iter(self.tracks)

    def __len__(self) -> int:
        return len(self.tracks)

    def __getitem__(self, k: int) -> PeopleTrack:
        return self.tracks[k]


def save_people(people: People, path: str | Path) -> None:
    meta = {"start": people.start, "num_frames": people.num_frames, "image_size": list(people.image_size),
            "mask_dir": people.mask_dir, "stats": people.stats,
            "tracks": [{"track_id": t.track_id, "mask_dir": t.mask_dir, "start": t.start} for t in people.tracks]}
    arrays = {f"t{k}_{name}": value for k, t in enumerate(people.tracks) for name, value in t.arrays().items()}
    np.savez(path, meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8), **arrays)


def load_people(path: str | Path) -> People:
    path = Path(path)
    try:
        z = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: not a people file ({exc})") from exc
    with z:
        if "meta" not in z.files:
            raise ValueError(f"{path}: not a people file (no meta entry)")
        meta = json.loads(z["meta"].tobytes())
        size = tuple(int(v) for v in meta["image_size"])
        tracks = []
        for k, info in enumerate(meta["tracks"]):
            label = z[f"t{k}_mask_label"]
            tracks.append(PeopleTrack(int(info["track_id"]), int(info["start"]), z[f"t{k}_detected"],
                                      z[f"t{k}_landmarks"], z[f"t{k}_world_landmarks"], z[f"t{k}_boxes"], size,
                                      info["mask_dir"], None if (label < 0).all() else label))
    return People(tracks, int(meta["start"]), int(meta["num_frames"]), size, meta["mask_dir"],
                  stats=meta.get("stats", {}))
