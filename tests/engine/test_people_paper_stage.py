"""TRAM's people stage put together: masks for the camera, DEVA's label maps on disk, tracks matched
to the detector's boxes, and the pipeline's choice of stage.

The detector and the segmenter here are scripted (boxes given per frame, masks = the boxes), so the
stage's own bookkeeping is checked exactly. DEVA is the real tracker on a tiny random network, with
its vote's projection replaced by one that leaves each detection in place (random weights would
scatter it), so detection frames carry the given masks.
"""

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from helpers.deva import identity_alignment, tiny_tracker
from tram_engine.people import load_people, save_people
from tram_engine.people.lite import CAMERA_MASK_DILATION
from tram_engine.people.paper.deva import DevaConfig, build_deva
from tram_engine.people.paper.stage import MODEL_FILES, detect_people_paper
from tram_engine.pipeline import ReconstructOptions, _paper_files, reconstruct

H, W, FRAMES = 96, 128, 12


def walker_box(k: int) -> np.ndarray:
    return np.array([10 + 4 * k, 20, 40 + 4 * k, 80, 0.95], np.float32)


STANDER = np.array([92, 30, 120, 70, 0.9], np.float32)
FAINT = np.array([0, 0, 20, 20, 0.4], np.float32)   # kept by the detector, never a track (score <= 0.5)


class ScriptedDetector:
    def __init__(self):
        self.calls = 0

    def detect(self, rgb):
        k, self.calls = self.calls, self.calls + 1
        assert rgb.shape == (H, W, 3) and rgb.dtype == np.uint8
        return np.stack([walker_box(k), STANDER, FAINT])


class BoxSegmenter:
    def segment(self, rgb, boxes):
        masks = np.zeros((len(boxes), H, W), bool)
        for n, (x1, y1, x2, y2) in enumerate(boxes.astype(int)):
            masks[n, y1:y2, x1:x2] = True
        return masks


@pytest.fixture(scope="module")
def tracked(tmp_path_factory, one_torch_thread):
    torch.manual_seed(0)
    out = tmp_path_factory.mktemp("people")
    tracker = tiny_tracker(build_deva(DevaConfig.tiny()).eval())
    identity_alignment(tracker)
    frames = [np.full((H, W, 3), 90 + 10 * k, np.uint8) for k in range(FRAMES)]
    people = detect_people_paper(frames, out, (W, H), (ScriptedDetector(), BoxSegmenter(), tracker), start=4,
                                 min_track_frames=1)
    return people, out


def test_camera_mask_is_the_union_of_every_person_dilated(tracked):
    people, out = tracked
    dilate = max(1, int(round(CAMERA_MASK_DILATION * W)))
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * dilate + 1, 2 * dilate + 1))
    for k in range(FRAMES):
        expected = np.zeros((H, W), np.uint8)
        for x1, y1, x2, y2, _ in (walker_box(k), STANDER, FAINT):
            expected[int(y1):int(y2), int(x1):int(x2)] = 255
        written = people.mask(4 + k)
        assert written is not None, f"no camera mask for frame {4 + k}"
        np.testing.assert_array_equal(written, cv2.dilate(expected, kernel))


def test_every_frame_gets_a_16_bit_label_map(tracked):
    people, out = tracked
    names = sorted(p.name for p in (out / "labels").iterdir())
    assert names == [f"{4 + k:06d}.png" for k in range(FRAMES)]
    assert cv2.imread(str(out / "labels" / names[0]), cv2.IMREAD_UNCHANGED).dtype == np.uint16


def test_tracks_carry_the_detector_boxes_where_the_association_accepts_them(tracked):
    people, _ = tracked
    assert people.num_frames == FRAMES and people.start == 4 and people.stats["backend"] == "tram-vitdet-sam-deva"
    assert len(people) >= 1
    # detection frames 0 and 5 hand DEVA the scripted masks (10 waits for a vote the clip ends before)
    for i in (0, 5):
        assert any(t.detected[i] and np.allclose(t.boxes[i], walker_box(i)[:4]) for t in people.tracks), i
    for track in people.tracks:
        for i in np.flatnonzero(track.detected):
            candidates = np.stack([walker_box(i), STANDER])[:, :4]
            assert np.isclose(candidates, track.boxes[i]).all(axis=1).any(), f"frame {i}: {track.boxes[i]}"
        assert not track.landmarks.any(), "TRAM's stage has no keypoints and must not invent any"


def test_a_track_mask_is_its_own_label_and_survives_the_people_file(tracked, tmp_path):
    people, _ = tracked
    save_people(people, tmp_path / "people.npz")
    again = load_people(tmp_path / "people.npz")
    walker = next(t for t in again.tracks if t.detected[0] and np.allclose(t.boxes[0], walker_box(0)[:4]))
    assert walker.mask_label.dtype == np.uint16
    mask = walker.mask(4) > 0
    # the vote over frames 0-2 keeps one of their walker masks for frame 0
    ious = []
    for k in range(3):
        box = np.zeros((H, W), bool)
        x1, y1, x2, y2, _ = walker_box(k).astype(int)
        box[y1:y2, x1:x2] = True
        ious.append((box & mask).sum() / (box | mask).sum())
    assert max(ious) > 0.95, ious


def test_the_pipeline_names_what_the_paper_people_stage_needs(tmp_path):
    options = ReconstructOptions(backend="paper", people_backend="paper", models=str(tmp_path))
    with pytest.raises(ValueError) as err:
        _paper_files(options)
    for file in MODEL_FILES.values():
        assert str(Path(tmp_path) / file) in str(err.value)
    with pytest.raises(ValueError, match="lite body fit needs BlazePose"):
        reconstruct(tmp_path / "none.mp4", tmp_path / "out.npz",
                    ReconstructOptions(people_backend="paper", body_backend="lite"))


def test_lite_stays_the_people_stage_unless_asked():
    assert ReconstructOptions().stage_backend("people") == "lite"
    assert ReconstructOptions(people_backend="paper").stage_backend("people") == "paper"
