"""TRAM's people stage: ViTDet boxes, one SAM mask per box, DEVA tracks, then each track's frames
matched to that frame's ViTDet box (tram-facts §1.2).

Per frame the union of the SAM masks goes to the camera (masks/<index>.png, dilated like the lite
stage's), and DEVA's label map, once final, to labels/<index>.png (16-bit: label k is the k-th
object DEVA created, and the track id). Nothing holds the masks of the whole video: per frame only the boxes stay in
memory. A track's frames are `detected` only where TRAM's association accepts a ViTDet box, and
that box (not the mask's) is the one VIMO crops, as in TRAM.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ...progress import NullReporter
from ..base import People, PeopleTrack
from ..lite import CAMERA_MASK_DILATION, MASK_WIDTH

BACKEND = "tram-vitdet-sam-deva"
MODEL_FILES = {"vitdet": "model_final_f05665.pkl", "sam": "sam_vit_h_4b8939.pth", "deva": "DEVA-propagation.pth"}


def load_people_models(files: dict, device: str = "cpu", precision: str = "fp32"):
    """files: {"vitdet", "sam", "deva"} -> paths. Each loader names its file when it refuses it."""
    from .deva_track import DevaTracker
    from .sam import SamSegmenter
    from .vitdet import ViTDetDetector

    return (ViTDetDetector.from_checkpoint(files["vitdet"], device=device, precision=precision),
            SamSegmenter.from_checkpoint(files["sam"], device=device, precision=precision),
            DevaTracker.from_checkpoint(files["deva"], device=device, precision=precision))


def detect_people_paper(frames, out_dir: str | Path, image_size: tuple, models, start: int = 0, reporter=None,
                        total: int = 0, min_track_frames: int | None = None) -> People:
    """frames: iterable of BGR images at the source size; models: (detector, segmenter, tracker) as
    load_people_models gives them (or the same roles built small, in tests)."""
    from .deva_track import associate, segment_boxes

    detector, segmenter, tracker = models
    reporter = reporter or NullReporter()
    W, H = image_size
    out_dir = Path(out_dir)
    union_dir, label_dir = out_dir / "masks", out_dir / "labels"
    union_dir.mkdir(parents=True, exist_ok=True)
    label_dir.mkdir(parents=True, exist_ok=True)
    mask_scale = min(1.0, MASK_WIDTH / W)
    mask_size = (max(1, int(round(W * mask_scale))), max(1, int(round(H * mask_scale))))
    dilate = max(1, int(round(CAMERA_MASK_DILATION * mask_size[0])))
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * dilate + 1, 2 * dilate + 1))

    detections: list[np.ndarray] = []          # per frame (N, 5): x1, y1, x2, y2, score
    segments: list[dict] = []                  # per frame: DEVA object id -> its mask's box (4,)

    def write_final(index: int, id_map: np.ndarray) -> None:
        # DEVA's object ids count up from 1 in creation order: they are the labels in the PNGs.
        if id_map.max(initial=0) > np.iinfo(np.uint16).max:
            raise ValueError(f"frame {index}: more than 65535 tracked objects")
        small = cv2.resize(id_map.astype(np.uint16), mask_size, interpolation=cv2.INTER_NEAREST)
        cv2.imwrite(str(label_dir / f"{index:06d}.png"), small)
        while len(segments) <= index - start:
            segments.append({})
        segments[index - start] = segment_boxes(id_map)

    count = 0
    for k, img in enumerate(frames):
        index = start + k
        rgb = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        dets = detector.detect(rgb)
        masks = segmenter.segment(rgb, dets[:, :4]) if len(dets) else np.zeros((0, H, W), bool)
        union = masks.any(axis=0).astype(np.uint8) * 255 if len(masks) else np.zeros((H, W), np.uint8)
        union = cv2.resize(union, mask_size, interpolation=cv2.INTER_AREA)
        cv2.imwrite(str(union_dir / f"{index:06d}.png"), cv2.dilate(((union >= 128) * 255).astype(np.uint8), kernel))
        detections.append(dets)
        for final_index, id_map in tracker.step(index, rgb, masks, dets[:, 4]):
            write_final(final_index, id_map)
        count = k + 1
        if k % 5 == 0:
            reporter.progress("people", count, total or count, f"ViTDet + SAM + DEVA: {len(dets)} people in view")
    if count == 0:
        raise ValueError("no frames to look for people in")
    for final_index, id_map in tracker.finish():
        write_final(final_index, id_map)
    reporter.progress("people", count, total or count, "ViTDet + SAM + DEVA")

    while len(segments) < count:
        segments.append({})
    matched = associate(segments, detections)   # object id -> (F,) det flags, (F, 5) det boxes
    # TRAM fits VIMO to runs of 16 matched frames; a short clip still keeps a track seen in a third of it.
    needed = min_track_frames if min_track_frames is not None else min(16, max(3, count // 3))
    tracks = []
    for obj, (flags, boxes) in matched.items():
        if flags.sum() < needed:
            continue
        label = np.where([obj in boxes_of_frame for boxes_of_frame in segments], obj, 0).astype(np.uint16)
        tracks.append(PeopleTrack(obj, start, flags, np.zeros((count, 33, 3)),
                                  np.zeros((count, 33, 3)), boxes[:, :4].astype(float), (int(W), int(H)),
                                  str(label_dir), mask_label=label))
    tracks.sort(key=lambda t: -t.prominence)
    stats = {"backend": BACKEND, "objects": len(matched), "kept": len(tracks),
             "detections_per_frame": float(np.mean([len(d) for d in detections]))}
    return People(tracks, start, count, (int(W), int(H)), str(union_dir), stats=stats)
