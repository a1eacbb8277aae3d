"""DEVA as TRAM runs it (lib/pipeline/deva_track.py), then TRAM's association of tracks to detections.

Per frame TRAM hands DEVA the SAM masks of the ViTDet boxes scored above 0.80, painted into one
index map largest first (so a smaller person wins an overlap), at DEVA's size (shorter side 480,
bilinear, > 0.5). Semi-online (detections every 5 frames, 3 voting frames):

* frames 0-2, 5-7, 10-12, ... wait in a buffer; at the buffer's last frame the detections of its
  frames are projected onto its first frame by the network and voted on (in-clip consensus: a
  segment is kept when its projections agree, IoU > 0.5, with those of other frames, chosen by the
  integer programme of DEVA's paper); the result is merged with the propagated tracks (IoU > 0.5)
  into the first frame's masks, which go into memory; the buffer's other frames are then propagated.
  Frames between buffers are only propagated. Output therefore lags by up to two frames.
* a track whose propagated mask is empty at more than 5 detection frames in a row is deleted; at
  most 50 objects are tracked at once (new ones are refused beyond that).
* memory: a frame goes into memory at each detection frame and every 5th frame; see deva_memory.py.

Label maps come back at the source size: the network's probabilities (the merged masks' logits at a
detection frame) resized bilinearly, then argmax. Object ids count up from 1 in creation order
(TRAM's DEVA draws random "long" ids in [256, 256^3); nothing reads their values). Only the current
buffer (at most 3 frames at DEVA's size) and the memory are held: no list of the video's masks.

Not reproduced: DEVA solves the consensus with pulp's CBC (or Gurobi); we solve the same programme
exactly (maximum-weight independent set, per connected component), so where two selections score
exactly the same the pick may differ. `suppress_small_objects` is a flag of DEVA's automatic SAM
mode and does nothing on this path.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from .deva import DevaConfig, DevaNetwork, aggregate, load_deva
from .deva_memory import MemoryManager, MemorySettings, readout, similarity, topk_softmax

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
_AUTOCAST = {"fp32": None, "fp16": torch.float16, "bf16": torch.bfloat16}


@dataclass(frozen=True)
class DevaSettings:
    """TRAM's DEVA arguments (tram-facts §1.2); the rest are DEVA's defaults."""
    size: int = 480                         # shorter side inside DEVA; <= 0 keeps the source size
    detection_every: int = 5
    num_voting_frames: int = 3
    detection_score: float = 0.80           # TRAM hands DEVA only the masks of boxes scored above this
    mem_every: int = 5
    chunk_size: int = 4
    max_num_objects: int = 50
    max_missed_detection_count: int = 5
    merge_iou: float = 0.5                  # propagated track vs consensus segment
    consensus_iou: float = 0.5              # segment vs segment inside the voting clip
    memory: MemorySettings = field(default_factory=MemorySettings)


@dataclass
class _Object:
    id: int
    missed: int = 0                         # detection frames in a row with an empty propagated mask


@dataclass
class _Frame:
    index: int                              # the caller's frame index
    source_size: tuple[int, int]            # (H, W)
    image: torch.Tensor                     # (3, Hp, Wp) normalised, padded to a multiple of 16
    mask: torch.Tensor | None               # (h, w) int64 index map of detections (buffered frames only)
    segments: int                           # labels 1..segments in mask


class DevaTracker:
    """step(index, rgb, masks, scores) for every frame in order, then finish(); both return the frames
    whose label maps became final, as (index, (H, W) uint16 object ids, 0 = background)."""

    def __init__(self, network: DevaNetwork, device: str | torch.device = "cpu",
                 settings: DevaSettings | None = None, precision: str = "fp32"):
        if precision not in _AUTOCAST:
            raise ValueError(f"precision {precision!r}: expected one of {', '.join(_AUTOCAST)}")
        self.device = torch.device(device)
        self.network = network.to(self.device).eval()
        self.settings = settings or DevaSettings()
        self.autocast_dtype = _AUTOCAST[precision]
        self.memory = MemoryManager(self.settings.memory, network.cfg.value_dim)
        self.objects: list[_Object] = []        # position + 1 = the object's channel ("temporary id")
        self.created = 0
        self.buffer: list[_Frame] = []
        self.cache: dict[int, dict] = {}        # features of buffered frames while the buffer is processed
        self.received = 0                       # frames given to step()
        self.next_voting = self.settings.num_voting_frames - 1
        self.current = -1                       # frames processed (DEVA's curr_ti)
        self.last_memory_frame = 0
        self.last_mask: torch.Tensor | None = None
        self.expected_index: int | None = None

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str = "cpu", precision: str = "fp32",
                        settings: DevaSettings | None = None, config: DevaConfig | None = None) -> DevaTracker:
        return cls(load_deva(path, "cpu", config), device=device, settings=settings, precision=precision)

    # --- the caller's side -----------------------------------------------------------------------------

    @torch.inference_mode()
    def step(self, index: int, rgb: np.ndarray, masks: np.ndarray, scores: np.ndarray) -> list:
        """rgb (H, W, 3) uint8; masks (N, H, W) bool: all of this frame's SAM masks; scores (N,): their
        ViTDet scores."""
        if self.expected_index is not None and index != self.expected_index:
            raise ValueError(f"DEVA needs every frame in order: got frame {index}, expected {self.expected_index}")
        self.expected_index = index + 1
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3:
            raise ValueError(f"frame {index}: expected an (H, W, 3) RGB image, got {rgb.shape}")
        masks, scores = np.asarray(masks, bool).reshape(-1, *rgb.shape[:2]), np.asarray(scores, float).reshape(-1)
        if len(masks) != len(scores):
            raise ValueError(f"frame {index}: {len(masks)} masks but {len(scores)} scores")
        image = self._input_image(rgb)
        ti = self.received
        self.received += 1
        s = self.settings
        if ti + s.num_voting_frames <= self.next_voting:
            return [self._propagate(_Frame(index, rgb.shape[:2], image, None, 0))]
        mask, segments = paint_detections(masks[scores > s.detection_score], image.shape[-2:])
        self.buffer.append(_Frame(index, rgb.shape[:2], self._pad(image), mask.to(self.device), segments))
        if ti != self.next_voting:
            return []
        self.next_voting += s.detection_every
        return self._process_buffer()

    @torch.inference_mode()
    def finish(self) -> list:
        """The frames still waiting for a vote, propagated without their detections (as TRAM's flush)."""
        out = [self._propagate(frame) for frame in self.buffer]
        self.buffer, self.cache = [], {}
        return out

    # --- the semi-online steps -------------------------------------------------------------------------

    def _process_buffer(self) -> list:
        mask, segments = self._vote()
        first, rest = self.buffer[0], self.buffer[1:]
        out = [self._final(first, self._incorporate(first, mask, segments))]
        out += [self._propagate(frame) for frame in rest]
        self.buffer, self.cache = [], {}
        return out

    def _incorporate(self, frame: _Frame, mask: torch.Tensor, segments: list[int]) -> torch.Tensor:
        """Merge the consensus (mask: (h, w) segment ids) into the tracks; the merged masks go into
        memory. Returns their logits (N + 1, h, w)."""
        self.current += 1
        feats = self._features(frame)
        new_mask = self._pad(mask)
        if self.memory.engaged:
            forward = torch.argmax(self._segment(feats), dim=0)
        else:
            forward = torch.zeros_like(new_mask)
        merged = self._drop_missing(self._merge(forward, new_mask, segments))
        self.last_mask = merged.unsqueeze(0).float()
        self._add_memory(frame.image, feats, self.last_mask)
        return self._unpad(aggregate(self.last_mask[0], dim=0), frame.mask.shape)

    def _propagate(self, frame: _Frame) -> tuple[int, np.ndarray]:
        self.current += 1
        image = frame.image if frame.mask is not None else self._pad(frame.image)
        feats = self._features(frame, image)
        prob = self._segment(feats)
        self.last_mask = prob[1:].unsqueeze(0)
        if self.current - self.last_memory_frame >= self.settings.mem_every:
            self._add_memory(image, feats, self.last_mask)
        return self._final(frame, self._unpad(prob, self._internal_size(frame)))

    def _segment(self, feats: dict) -> torch.Tensor:
        """Probabilities (N + 1, Hp, Wp), background first, from memory; the sensory memory moves on."""
        hp, wp = feats["key"].shape[-2] * 16, feats["key"].shape[-1] * 16
        if not self.memory.engaged:
            warnings.warn("DEVA: segmenting without memory (no tracked object yet)", RuntimeWarning)
            return torch.zeros(1, hp, wp, device=self.device)
        ids = [obj.id for obj in self.objects]
        readouts = self.memory.match(feats["key"][0], feats["selection"][0])
        memory_readout = torch.stack([readouts[obj] for obj in ids]).unsqueeze(0)
        with self._autocast():
            sensory, prob = self.network.segment(feats["features"], memory_readout,
                                                 self.memory.get_sensory(ids, feats["key"]), self.last_mask,
                                                 self.settings.chunk_size)
        self.memory.set_sensory(sensory, ids)
        return prob[0].float()

    def _add_memory(self, image: torch.Tensor, feats: dict, prob: torch.Tensor) -> None:
        if prob.shape[1] == 0:
            return                                # nothing tracked: DEVA adds nothing (and keeps its clock)
        ids = [obj.id for obj in self.objects]
        with self._autocast():
            value, sensory = self.network.encode_mask(image[None], feats["features"],
                                                      self.memory.get_sensory(ids, feats["key"]), prob,
                                                      self.settings.chunk_size)
        self.memory.add(feats["key"][0], feats["shrinkage"][0], feats["selection"][0], value[0], ids)
        self.last_memory_frame = self.current
        self.memory.set_sensory(sensory, ids)

    def _merge(self, forward: torch.Tensor, new_mask: torch.Tensor, segments: list[int]) -> torch.Tensor:
        """DEVA's match-and-merge: each consensus segment (in order) takes the first unmatched track
        with IoU > 0.5, or becomes a new object; everything is painted largest first (a matched pair
        by its union). A track that is not matched keeps its propagated mask; an empty one counts a
        miss. Returns the one-hot masks (N', Hp, Wp) in the objects' order (new objects last).

        The object cap counts the objects tracked now, as DEVA's later sources do; an earlier DEVA
        counted every object ever created. Which of the two TRAM's pin (3911986) has is not in the
        sources we could read; they differ only once 50 objects have come and gone."""
        ours = [forward == k + 1 for k in range(len(self.objects))]
        new = [new_mask == seg for seg in segments]
        limit = self.settings.max_num_objects
        if limit > 0 and len(self.objects) + len(new) > limit:
            warnings.warn(f"DEVA: more than {limit} objects; this frame's new objects are not added", RuntimeWarning)
            new = []
        our_area = [int(m.sum()) for m in ours]
        new_area = [int(m.sum()) for m in new]
        matched: dict[int, int] = {}
        painting = []                             # (area, kind, position) in DEVA's order
        for n, new_m in enumerate(new):
            for k, our_m in enumerate(ours):
                if k in matched:
                    continue
                inter = int((new_m & our_m).sum())
                union = new_area[n] + our_area[k] - inter
                if inter > 0 and inter / union > self.settings.merge_iou:
                    matched[k] = n
                    painting.append((union, "matched", k))
                    break
            else:
                painting.append((new_area[n], "new", n))
        painting += [(our_area[k], "ours", k) for k in range(len(ours)) if k not in matched]
        merged = torch.zeros_like(forward)
        tracked = list(self.objects)
        for _, kind, pos in sorted(painting, key=lambda item: -item[0]):
            if kind == "new":
                obj = self._new_object()
                merged[new[pos]] = obj.id
                continue
            obj = tracked[pos]
            merged[ours[pos]] = obj.id
            if kind == "matched":
                merged[new[matched[pos]]] = obj.id
                obj.missed = 0
            else:
                obj.missed = obj.missed + 1 if our_area[pos] < 1 else 0
        if not self.objects:
            return torch.zeros(0, *merged.shape, dtype=torch.bool, device=merged.device)
        return torch.stack([merged == obj.id for obj in self.objects])

    def _drop_missing(self, merged: torch.Tensor) -> torch.Tensor:
        """Delete the tracks missed at more than max_missed_detection_count detection frames in a row,
        from the objects, the memory and the merged masks (N, Hp, Wp)."""
        keep = [k for k, obj in enumerate(self.objects) if obj.missed <= self.settings.max_missed_detection_count]
        if len(keep) == len(self.objects):
            return merged
        self.objects = [self.objects[k] for k in keep]
        self.memory.purge_except([obj.id for obj in self.objects])
        return merged[keep]

    def _new_object(self) -> _Object:
        self.created += 1
        if self.created > np.iinfo(np.uint16).max:
            raise ValueError("DEVA: more than 65535 objects in one video; label maps are 16-bit")
        obj = _Object(self.created)
        self.objects.append(obj)
        return obj

    # --- in-clip consensus -----------------------------------------------------------------------------

    def _vote(self) -> tuple[torch.Tensor, list[int]]:
        """Project every buffered frame's detections onto the first frame and keep the segments the
        programme selects. Returns an (h, w) map of segment ids (1..) and the kept ids, in id order."""
        key_frame = self.buffer[0]
        size = key_frame.mask.shape
        projected, frame_ids, area, region = [], [], {}, {}
        total = 0
        for frame in self.buffer:
            ids = list(range(total + 1, total + frame.segments + 1))
            total += frame.segments
            frame_ids.append(ids)
            if not ids:
                projected.append(None)
                continue
            if frame is key_frame:
                local = frame.mask
            else:
                local = torch.argmax(self._unpad(self._align(frame, key_frame), size), dim=0)
            remapped = torch.zeros_like(local)
            for k, seg in enumerate(ids):
                inside = local == k + 1
                remapped[inside] = seg
                area[seg], region[seg] = int(inside.sum()), inside
            projected.append(remapped)
        if total == 0:
            return torch.zeros(size, dtype=torch.int64, device=self.device), []
        iou = np.zeros((total, total), np.float32)
        partners: dict[int, list[int]] = {}
        for i in range(len(self.buffer)):
            for j in range(i + 1, len(self.buffer)):
                if projected[i] is None or projected[j] is None:
                    continue
                pairs = torch.bincount((projected[i] * (total + 1) + projected[j]).flatten(),
                                       minlength=(total + 1) ** 2).view(total + 1, total + 1).cpu().numpy()
                taken = set()
                for a in frame_ids[i]:
                    for b in frame_ids[j]:
                        inter = int(pairs[a, b])
                        if b in taken or inter == 0:
                            continue
                        value = inter / (area[a] + area[b] - inter)
                        if value > self.settings.consensus_iou:
                            partners.setdefault(a, []).append(b)
                            partners.setdefault(b, []).append(a)
                            taken.add(b)
                            iou[a - 1, b - 1] = value
                            break
        iou = iou + iou.T
        conflict = iou > 0.49
        chosen = select_segments(iou * conflict, conflict)
        kept = [seg for seg in range(1, total + 1) if chosen[seg - 1]]
        out = torch.zeros(size, dtype=torch.int64, device=self.device)
        for seg in sorted(kept, key=lambda s: -area[s]):
            out[region[seg]] = seg
        return out, kept

    def _align(self, source: _Frame, target: _Frame) -> torch.Tensor:
        """The source frame's detections segmented in the target frame from a one-frame memory of the
        source: probabilities (n + 1, Hp, Wp)."""
        src, tar = self._features(source), self._features(target)
        one_hot = torch.stack([self._pad(source.mask) == k + 1 for k in range(source.segments)]).float()[None]
        h16, w16 = src["key"].shape[-2:]
        sensory = torch.zeros(1, source.segments, self.network.cfg.value_dim, h16, w16, device=self.device)
        with self._autocast():
            value, sensory = self.network.encode_mask(source.image[None], src["features"], sensory, one_hot,
                                                      self.settings.chunk_size)
        affinity, _ = topk_softmax(similarity(src["key"][0].flatten(1), src["shrinkage"][0].flatten(1),
                                              tar["key"][0].flatten(1), tar["selection"][0].flatten(1)),
                                   self.settings.memory.top_k)
        memory_readout = readout(affinity, value[0].flatten(2)).view(1, source.segments, -1, h16, w16)
        with self._autocast():
            _, prob = self.network.segment(tar["features"], memory_readout, sensory, one_hot,
                                           self.settings.chunk_size, update_sensory=False)
        return prob[0].float()

    # --- tensors ---------------------------------------------------------------------------------------

    def _autocast(self):
        return torch.autocast(self.device.type, dtype=self.autocast_dtype, enabled=self.autocast_dtype is not None)

    def _features(self, frame: _Frame, image: torch.Tensor | None = None) -> dict:
        key = id(frame)
        if key not in self.cache:
            with self._autocast():
                feats = self.network.encode_image((frame.image if image is None else image)[None])
            if frame.mask is None:
                return feats                      # a frame outside the buffer is used once
            self.cache[key] = feats
        return self.cache[key]

    def _input_image(self, rgb: np.ndarray) -> torch.Tensor:
        """DEVA's input: [0, 1], ImageNet-normalised, shorter side to `size` (bilinear, sides truncated)."""
        image = torch.from_numpy(np.ascontiguousarray(rgb)).to(self.device).permute(2, 0, 1).float() / 255
        mean = torch.tensor(IMAGENET_MEAN, device=self.device)[:, None, None]
        std = torch.tensor(IMAGENET_STD, device=self.device)[:, None, None]
        image = (image - mean) / std
        h, w = rgb.shape[:2]
        if self.settings.size > 0:
            scale = self.settings.size / min(h, w)
            image = F.interpolate(image[None], (int(h * scale), int(w * scale)), mode="bilinear",
                                  align_corners=False)[0]
        return image

    def _internal_size(self, frame: _Frame) -> tuple[int, int]:
        return tuple(frame.mask.shape) if frame.mask is not None else tuple(frame.image.shape[-2:])

    @staticmethod
    def _pad(t: torch.Tensor) -> torch.Tensor:
        """Zero-pad the last two axes to multiples of 16, split evenly (the extra pixel after)."""
        h, w = t.shape[-2:]
        ph, pw = -h % 16, -w % 16
        return F.pad(t, (pw // 2, pw - pw // 2, ph // 2, ph - ph // 2))

    @staticmethod
    def _unpad(t: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
        top, left = (t.shape[-2] - size[0]) // 2, (t.shape[-1] - size[1]) // 2
        return t[..., top:top + size[0], left:left + size[1]]

    def _final(self, frame: _Frame, prob: torch.Tensor) -> tuple[int, np.ndarray]:
        """(index, label map at the source size): channel by channel bilinear resize, first maximum wins."""
        H, W = frame.source_size
        best = best_channel = None
        for c in range(prob.shape[0]):
            channel = F.interpolate(prob[c][None, None].float(), (H, W), mode="bilinear", align_corners=False)[0, 0]
            if best is None:
                best, best_channel = channel, torch.zeros((H, W), dtype=torch.int64, device=channel.device)
            else:
                better = channel > best
                best = torch.where(better, channel, best)
                best_channel[better] = c
        ids = torch.tensor([0] + [obj.id for obj in self.objects], device=best_channel.device)
        return frame.index, ids[best_channel].cpu().numpy().astype(np.uint16)


def paint_detections(masks: np.ndarray, size: tuple[int, int]) -> tuple[torch.Tensor, int]:
    """TRAM's transform_masks: masks (N, H, W) bool -> (h, w) int64 index map at DEVA's size, painted
    largest first (by source area) so smaller masks win overlaps; a mask that vanishes in the resize
    takes no label. Returns the map and the number of labels."""
    out = torch.zeros(size, dtype=torch.int64)
    if len(masks) == 0:
        return out, 0
    areas = masks.reshape(len(masks), -1).sum(1)
    label = 0
    for k in np.argsort(areas, kind="stable")[::-1]:
        small = F.interpolate(torch.from_numpy(masks[k]).float()[None, None], size, mode="bilinear",
                              align_corners=False)[0, 0] > 0.5
        if small.any():
            label += 1
            out[small] = label
    return out, label


def select_segments(iou: np.ndarray, conflict: np.ndarray) -> list[bool]:
    """DEVA's consensus programme: choose segments x maximising sum_i x_i (2 sum_j iou_ij - 1) with
    no two chosen segments in conflict (IoU > 0.5). Solved exactly: only segments of positive weight
    can help, and the conflict graph splits into small components (one segment has at most one
    partner per other voting frame); each is a maximum-weight independent set by branch and bound."""
    weight = 2 * iou.sum(0) - 1
    useful = [i for i in range(len(weight)) if weight[i] > 0]
    neighbours = {i: {j for j in useful if j != i and conflict[i, j]} for i in useful}
    chosen, seen = [False] * len(weight), set()
    for start in useful:
        if start in seen:
            continue
        component, todo = [], [start]
        while todo:
            node = todo.pop()
            if node not in seen:
                seen.add(node)
                component.append(node)
                todo += neighbours[node] - seen
        for node in _independent_set(sorted(component, key=lambda i: (-weight[i], i)), weight, neighbours):
            chosen[node] = True
    return chosen


def _independent_set(nodes: list[int], weight: np.ndarray, neighbours: Mapping[int, set]) -> set:
    best = [-1.0, set()]

    def search(pos: int, picked: set, blocked: set, total: float) -> None:
        if total + sum(weight[n] for n in nodes[pos:] if n not in blocked) <= best[0]:
            return
        if pos == len(nodes):
            best[:] = [total, set(picked)]
            return
        node = nodes[pos]
        if node not in blocked:
            search(pos + 1, picked | {node}, blocked | neighbours[node], total + float(weight[node]))
        search(pos + 1, picked, blocked, total)

    search(0, set(), set(), 0.0)
    return best[1]


# --- TRAM's association of tracks to detections -------------------------------------------------------------

def segment_boxes(label_map: np.ndarray) -> dict[int, np.ndarray]:
    """Each object's mask box (x_min, y_min, x_max, y_max) in pixel indices, as torchvision's
    masks_to_boxes gives it (TRAM's seg_box)."""
    boxes = {}
    for obj in np.unique(label_map):
        if obj == 0:
            continue
        ys, xs = np.nonzero(label_map == obj)
        boxes[int(obj)] = np.array([xs.min(), ys.min(), xs.max(), ys.max()], np.float32)
    return boxes


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """TRAM's box_iou: (N, >=4) x (M, >=4) -> (N, M), areas (x2 - x1) * (y2 - y1), no +1."""
    a, b = np.asarray(a, np.float32)[:, :4], np.asarray(b, np.float32)[:, :4]
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    wh = np.clip(np.minimum(a[:, None, 2:], b[:, 2:]) - np.maximum(a[:, None, :2], b[:, :2]), 0, None)
    inter = wh[..., 0] * wh[..., 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        return inter / (area_a[:, None] + area_b - inter)


def associate(track_boxes_per_frame: Sequence[Mapping[int, np.ndarray]], detections_per_frame: Sequence[np.ndarray],
              iou: float = 0.5, score: float = 0.5) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """TRAM's matching of each DEVA object's mask box to that frame's ViTDet boxes (x1, y1, x2, y2,
    score; all of them, not only those DEVA was given): the best-IoU box is the object's detection
    when IoU > `iou` and its score > `score`.

    Returns per object id: (flags (F,) bool, boxes (F, 5)) over all F frames; a frame where the
    object is absent or unmatched has flag False and a zero box."""
    frames = len(track_boxes_per_frame)
    if len(detections_per_frame) != frames:
        raise ValueError(f"{frames} frames of tracks but {len(detections_per_frame)} of detections")
    out: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for f, (tracks, dets) in enumerate(zip(track_boxes_per_frame, detections_per_frame)):
        dets = np.asarray(dets, np.float32).reshape(-1, 5)
        for obj, box in tracks.items():
            flags, boxes = out.setdefault(int(obj), (np.zeros(frames, bool), np.zeros((frames, 5), np.float32)))
            if len(dets) == 0:
                continue
            overlap = box_iou(dets, np.asarray(box, np.float32).reshape(1, 4))[:, 0]
            best = int(np.argmax(overlap))
            # a NaN (two empty boxes) propagates through max as in torch, and is never a match
            if np.max(overlap) > iou and dets[best, 4] > score:
                flags[f] = True
                boxes[f] = dets[best]
    return out
