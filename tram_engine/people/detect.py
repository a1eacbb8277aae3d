"""Several people per frame with BlazePose (mediapipe Tasks API PoseLandmarker, offline bundle).

Passes, because BlazePose's detector squeezes the whole frame into 224x224, leans on the face and
merges overlapping people, so it misses small people, people seen from behind and people in a group:
  full   VIDEO mode on the whole frame (its landmark model follows a pose between frames);
  finder a whole-frame person finder (tram_engine.people.finders, e.g. MoveNet) for the people the
         full pass did not find: BlazePose's landmark model on an ROI aligned from the finder's
         keypoints (RoiPose: no face needed), else a seeded crop around the finder's box;
  seeded where a tracked person is predicted to be, for each track not found otherwise (keeps
         small or turning people): the ROI landmark model aligned by the track's last keypoints
         where there is one, else IMAGE mode on a square crop;
  scan   IMAGE mode on overlapping square tiles every `scan_every` frames (finds small newcomers).
Where the landmark model, on a person half behind another, describes the one in front, it looks again
with the people already found painted grey. Poses that describe the same body (duplicates from
overlapping passes, or a pose of part of a body) are merged, best first.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .boxes import VISIBLE, box_iou, keypoint_distance
from .bundle import import_mediapipe, pose_bundle

WORK_LONG_SIDE = 1280        # frames are handed to mediapipe at most this large
SEED_CROP_FACTOR = 1.8       # seeded crop side, in predicted box heights
MIN_CROP_PX = 160
TILE_OVERLAP = 0.4
MASK_THRESHOLD = 0.5
SAME_PERSON_REACH = 0.3      # body heights between a finder's keypoints and a pose of the same person


@dataclass
class Detection:
    landmarks: np.ndarray    # (33,3) u, v (work pixels), visibility
    world: np.ndarray        # (33,3) metres, hip-centred
    mask: np.ndarray | None  # (h,w) float 0..1 at work size, or None
    source: str              # "full", "finder", "seeded" or "scan"
    box: np.ndarray = None   # (4,) from the seen landmarks
    score: float = 0.0       # mean landmark visibility

    def __post_init__(self):
        self.box = landmark_box(self.landmarks)
        self.score = float(self.landmarks[:, 2].mean())


def landmark_box(lm: np.ndarray) -> np.ndarray:
    """Box of all 33 landmarks: the model places hidden ones too, so the box keeps the whole body's
    extent when legs are occluded (a box of the seen ones halves and doubles from frame to frame)."""
    return np.array([lm[:, 0].min(), lm[:, 1].min(), lm[:, 0].max(), lm[:, 1].max()])


def same_body(a: Detection, b: Detection) -> bool:
    """Two poses of one body: their commonly seen landmarks lie within 15% of the body's height."""
    both = (a.landmarks[:, 2] > VISIBLE) & (b.landmarks[:, 2] > VISIBLE)
    height = max(a.box[3] - a.box[1], b.box[3] - b.box[1], 1.0)
    if both.sum() >= 4:
        d = np.linalg.norm(a.landmarks[both, :2] - b.landmarks[both, :2], axis=1)
        return float(np.median(d)) < 0.15 * height
    return float(box_iou(a.box, b.box)[0, 0]) > 0.7


COCO_IN_BLAZEPOSE = (0, 2, 5, 7, 8, 11, 12, 13, 14, 15, 16, 23, 24, 25, 26, 27, 28)   # the 17 COCO keypoints


def found_already(person, dets: list[Detection]) -> bool:
    """A finder's person is one of the poses: their shared keypoints within 15% of the body's height
    (the boxes alone confuse two boxers in a clinch), else boxes overlapping at IoU > 0.5."""
    for d in dets:
        if person.keypoints is not None:
            coco = d.landmarks[list(COCO_IN_BLAZEPOSE)]
            both = (person.keypoints[:, 2] > 0.3) & (coco[:, 2] > VISIBLE)
            if both.sum() >= 4:
                dist = np.linalg.norm(person.keypoints[both, :2] - coco[both, :2], axis=1)
                if float(np.median(dist)) < 0.15 * max(d.box[3] - d.box[1], 1.0):
                    return True
                continue
        if float(box_iou(person.box, d.box)[0, 0]) > 0.5:
            return True
    return False


def mask_inside(pose: Detection, other: Detection, share: float = 0.6, smaller: float = 0.75) -> bool:
    """`pose` is smaller than `other` (box height) and most of its mask lies on `other`'s: it describes
    part of that body (a person behind another shows where the other does not). A pose as large is
    a second reading of the body, which the tracker may prefer (the ROI model on a crouching player)."""
    if pose.mask is None or other.mask is None:
        return False
    if pose.box[3] - pose.box[1] > smaller * (other.box[3] - other.box[1]):
        return False
    H, W = pose.mask.shape
    x1, y1, x2, y2 = np.clip(np.round(pose.box).astype(int), 0, [W, H, W, H])
    mine = pose.mask[y1:y2, x1:x2] > MASK_THRESHOLD
    if not mine.any():
        return False
    return float((mine & (other.mask[y1:y2, x1:x2] > MASK_THRESHOLD)).sum()) > share * float(mine.sum())


def on_hidden(pose: Detection, hidden: np.ndarray, share: float = 0.5) -> bool:
    """Most of `pose`'s mask lies on the pixels painted grey: the model took the grey silhouette of the
    person painted out for a person (a crouching player's, twice his own mask)."""
    if pose.mask is None:
        return False
    mine = pose.mask > MASK_THRESHOLD
    return float((mine & hidden).sum()) > share * max(float(mine.sum()), 1.0)


def close_to(pose: Detection, seed, reach: float = 0.25) -> bool:
    """A pose found where a track was predicted is that person, not someone passing in front: its
    keypoints lie near the predicted ones (median within `reach` body heights)."""
    coco = pose.landmarks[list(COCO_IN_BLAZEPOSE)]
    return keypoint_distance(seed.keypoints, coco, seed.box[3] - seed.box[1]) < reach


def merge_duplicates(dets: list[Detection]) -> list[Detection]:
    """Best-scoring first; a pose of a body already kept is dropped."""
    kept: list[Detection] = []
    for d in sorted(dets, key=lambda d: -d.score):
        if not any(same_body(d, k) for k in kept):
            kept.append(d)
    return kept


def square_tiles(W: int, H: int, overlap: float = TILE_OVERLAP) -> list[tuple[int, int, int]]:
    """(x, y, side) squares of the short side, overlapping, covering the frame."""
    side = min(W, H)
    long = max(W, H)
    if long <= side * 1.2:
        return []
    n = int(np.ceil((long - side) / (side * (1 - overlap)))) + 1
    offsets = np.linspace(0, long - side, n).round().astype(int)
    return [(int(o), 0, side) if W >= H else (0, int(o), side) for o in offsets]


class MultiPoseDetector:
    """Poses of every person in each frame, in work pixels. Call `detect` once per frame, in order."""

    def __init__(self, image_size: tuple, fps: float, max_poses: int = 6, scan_every: int = 10,
                 max_seeded: int = 4, cache_dir=None, finder=None, roi_pose=None, find_every: int = 1):
        """finder: a callable rgb -> [PersonBox] (tram_engine.people.finders), run every `find_every`
        frames; roi_pose: a tram_engine.people.finders.RoiPose for the people it finds and the tracked
        people (without it they seed crops)."""
        mp = import_mediapipe()
        from mediapipe.tasks.python import BaseOptions, vision

        self._mp = mp
        W, H = image_size
        self.scale = min(1.0, WORK_LONG_SIDE / max(W, H))
        self.work_size = (max(1, int(round(W * self.scale))), max(1, int(round(H * self.scale))))
        self.fps = float(fps or 30.0)
        self.scan_every = scan_every
        self.max_seeded = max_seeded
        self.finder, self.roi_pose, self.find_every = finder, roi_pose, max(1, find_every)
        bundle = str(pose_bundle(cache_dir))

        def make(mode, poses):
            options = vision.PoseLandmarkerOptions(base_options=BaseOptions(model_asset_path=bundle),
                                                   running_mode=mode, num_poses=poses,
                                                   output_segmentation_masks=True)
            return vision.PoseLandmarker.create_from_options(options)

        self._make = make
        self._modes = vision.RunningMode
        self._full = make(vision.RunningMode.VIDEO, max_poses)
        self._crop_landmarkers: dict[int, object] = {}    # made on first use (about 0.5 s each)
        self._tiles = square_tiles(*self.work_size)
        self._count = 0
        self.unposed: list[np.ndarray] = []    # the last frame's finder boxes that no pose describes
        self.confirmed: list[bool] | None = None    # per pose of the last frame: a finder's person is it
        k = max(1, int(round(0.01 * self.work_size[0])))     # the people painted out reach 1% of the width further
        self._hide_kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * k + 1, 2 * k + 1))
        self.passes = {"full": 0, "finder": 0, "roi": 0, "seeded": 0, "scan": 0}

    def close(self):
        for landmarker in (self._full, *self._crop_landmarkers.values()):
            landmarker.close()

    def _crop_landmarker(self, poses: int):
        if poses not in self._crop_landmarkers:
            self._crop_landmarkers[poses] = self._make(self._modes.IMAGE, poses)
        return self._crop_landmarkers[poses]

    def work_image(self, bgr: np.ndarray) -> np.ndarray:
        if self.scale < 1.0:
            bgr = cv2.resize(bgr, self.work_size, interpolation=cv2.INTER_AREA)
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    def _image(self, rgb):
        return self._mp.Image(image_format=self._mp.ImageFormat.SRGB, data=np.ascontiguousarray(rgb))

    def _poses(self, result, x0: int, y0: int, w: int, h: int, source: str) -> list[Detection]:
        out = []
        masks = result.segmentation_masks or []
        W, H = self.work_size
        for k, (lms, wls) in enumerate(zip(result.pose_landmarks, result.pose_world_landmarks)):
            lm = np.array([(x0 + p.x * w, y0 + p.y * h, p.visibility if p.visibility is not None else 0.0)
                           for p in lms])
            wl = np.array([(p.x, p.y, p.z) for p in wls])
            mask = None
            if k < len(masks):
                local = masks[k].numpy_view()
                if (w, h) == (W, H):
                    mask = np.array(local, dtype=np.float32)
                else:
                    mask = np.zeros((H, W), np.float32)
                    mask[y0:y0 + h, x0:x0 + w] = local[:h, :w]
            out.append(Detection(lm, wl, mask, source))
        return out

    def _crop(self, rgb, x: int, y: int, side: int, landmarker, source: str) -> list[Detection]:
        W, H = self.work_size
        x, y = int(np.clip(x, 0, max(0, W - side))), int(np.clip(y, 0, max(0, H - side)))
        w, h = min(side, W - x), min(side, H - y)
        self.passes[source] += 1
        return self._poses(landmarker.detect(self._image(rgb[y:y + h, x:x + w])), x, y, w, h, source)

    def _roi(self, rgb, person, dets: list[Detection], source: str = "finder") -> Detection | None:
        """BlazePose's landmark model on the ROI aligned from `person` (a finder's person or a track's
        prediction). Where it describes a body already found, or a body away from the person's
        keypoints, it looked at the person in front: it looks again with the people found hidden."""
        if self.roi_pose is None:
            return None
        from .finders import roi_from_keypoints

        roi = roi_from_keypoints(person)
        pose = self._roi_pose(rgb, roi, source)
        # A finder's keypoints are this frame's, a prediction's are last frame's: only those are checked.
        if pose is not None and self._describes(pose, person, dets, near_keypoints=source != "finder"):
            return pose
        if pose is not None and person.keypoints is not None and any(
                same_body(pose, d) and close_to(d, person, SAME_PERSON_REACH) for d in dets):
            return None         # the pose found already is this person's: nobody behind to look for
        hidden = self._hidden(dets, roi)
        if hidden is None:
            return None
        pose = self._roi_pose(rgb, roi, source, hidden)
        if pose is None or on_hidden(pose, hidden) or not self._describes(pose, person, dets, near_keypoints=True):
            return None
        return pose

    def _roi_pose(self, rgb, roi, source: str, hidden=None) -> Detection | None:
        self.passes["roi"] += 1
        found = self.roi_pose(rgb, roi, hidden)
        if found is None:
            return None
        landmarks, world, mask, _ = found
        return Detection(landmarks, world, mask, source)

    @staticmethod
    def _describes(pose: Detection, person, dets: list[Detection], near_keypoints: bool) -> bool:
        """A new pose of `person`: no duplicate of a pose found (by its keypoints, or by its mask lying
        on another's: a pose of a walker's backpack inside his own), and, if asked, near the keypoints
        it was aligned from."""
        if any(same_body(pose, d) or mask_inside(pose, d) for d in dets):
            return False
        return not near_keypoints or person.keypoints is None or close_to(pose, person)

    def _hidden(self, dets: list[Detection], roi) -> np.ndarray | None:
        """The masks of the poses found whose box reaches into the ROI, dilated."""
        centre, side, _ = roi
        reach = np.array([*(centre - side / 2), *(centre + side / 2)])
        near = [d for d in dets if d.mask is not None and box_iou(reach, d.box)[0, 0] > 0]
        if not near:
            return None
        cover = np.zeros(near[0].mask.shape, np.uint8)
        for d in near:
            cover |= (d.mask > MASK_THRESHOLD).astype(np.uint8)
        return cv2.dilate(cover, self._hide_kernel) > 0

    def finds(self, index: int) -> bool:
        """Whether the finder runs on the index-th frame (from 0) handed to `detect`."""
        return self.finder is not None and index % self.find_every == 0

    def detect(self, rgb: np.ndarray, predicted: list[np.ndarray] = (), predicted_landmarks=None,
               found=None) -> list[Detection]:
        """rgb: the work image. predicted: boxes (work pixels) where tracked people should be, and
        predicted_landmarks their (33,3) landmarks there (optional, in the same order). found: the
        finder's people on this frame where the caller ran the finder already, else None.
        Afterwards `unposed` holds the boxes (work pixels) of the finder's people that no pose
        describes: BlazePose gives up on a person half behind another, who still moves in the picture.
        `confirmed` says, per pose returned, whether one of the finder's people is that pose, or is
        None where the finder did not run on this frame."""
        W, H = self.work_size
        timestamp = int(round(self._count * 1000.0 / self.fps))
        self._count += 1
        self.passes["full"] += 1
        dets = self._poses(self._full.detect_for_video(self._image(rgb), timestamp), 0, 0, W, H, "full")
        from .finders import PersonBox

        landmarks = list(predicted_landmarks) if predicted_landmarks is not None else [None] * len(predicted)
        seeds = [PersonBox(np.asarray(b, float), 0.0, None if lm is None else lm[list(COCO_IN_BLAZEPOSE)])
                 for b, lm in zip(predicted, landmarks)]
        seeded = 0
        people = []
        finder_ran = self.finds(self._count - 1)
        if finder_ran:
            self.passes["finder"] += 1
            people = self.finder(rgb) if found is None else found
            # A finder's box is this frame's evidence: it replaces the prediction of the same person.
            boxes = np.array([p.box for p in people]).reshape(-1, 4)
            seeds = [p for p in seeds if not len(boxes) or box_iou(p.box, boxes).max() <= 0.3]
            for person in people:
                if seeded >= self.max_seeded or found_already(person, dets):
                    continue
                pose = self._roi(rgb, person, dets)
                if pose is not None:
                    dets.append(pose)
                    seeded += 1
                else:
                    seeds.insert(0, PersonBox(person.box, person.score))
        for seed in seeds:
            if seeded >= self.max_seeded:
                break
            box = seed.box
            if dets and box_iou(box, np.array([d.box for d in dets])).max() > 0.3:
                continue
            if seed.keypoints is not None and self.roi_pose is not None:
                pose = self._roi(rgb, seed, dets, "seeded")
                if pose is not None:
                    dets.append(pose)
                    seeded += 1
                continue
            cx, cy = 0.5 * (box[0] + box[2]), 0.5 * (box[1] + box[3])
            side = int(min(max(SEED_CROP_FACTOR * max(box[3] - box[1], box[2] - box[0]), MIN_CROP_PX), W, H))
            dets += self._crop(rgb, int(cx - side / 2), int(cy - side / 2), side, self._crop_landmarker(1), "seeded")
            seeded += 1
        if self.scan_every and (self._count - 1) % self.scan_every == 0:
            for x, y, side in self._tiles:
                dets += self._crop(rgb, x, y, side, self._crop_landmarker(4), "scan")
        dets = merge_duplicates(dets)
        is_pose = np.zeros((len(people), len(dets)), bool)      # finder's person i is pose j
        for i, p in enumerate(people):
            is_pose[i] = [found_already(p, [d]) for d in dets]
        self.unposed = [p.box for p, row in zip(people, is_pose) if not row.any()]
        self.confirmed = is_pose.any(axis=0).tolist() if finder_ran else None
        return dets
