"""Identities across frames: each track is one person for the whole take (numpy + scipy only).

Per frame, detections (boxes, keypoints, an appearance vector) are matched to tracks in three
rounds, each pairing the closest track and detection first (a minimum-cost assignment that pairs as
many as it can gives a body to a track lost a moment ago, and the body's own track a newcomer at the
edge of its gate): first the confirmed tracks seen in the last few frames (box
overlap with the predicted box, keypoint distance, appearance, which also gates), then the
tentative tracks by the same cost, then the lost tracks
(predicted position and size, with a gate that widens with the time lost, and appearance:
re-identification after an occlusion or after leaving the frame). A body a recent track would take
that clearly looks like a track lost a moment ago goes to that one. A detection nobody claims
starts a tentative track that needs `min_hits` detections in a row to be confirmed. At the end,
two tracks that followed one body at the same time are joined, a track that starts where a lost
one would have been found again continues it (after its end or in a gap of it), short or ghost
tracks are dropped, and tracks are numbered by first appearance.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .boxes import box_iou, keypoint_distance

INFEASIBLE = 1e6


@dataclass
class TrackerSettings:
    min_hits: int = 3              # detections in a row before a new track counts
    recent_frames: int = 3         # a track missed for fewer frames is matched in the first round
    max_lost_frames: int = 300     # how long a lost track can still be re-identified
    min_track_frames: int = 15     # shorter tracks are dropped as ghosts
    max_appearance_distance: float = 0.45   # Bhattacharyya distance for re-identification
    # Frame to frame a body's colours change with its pose and the light (0.45 split a tennis
    # player's track and a paraglider's); beyond this it is someone else.
    max_match_appearance_distance: float = 0.7
    appearance_weight: float = 1.5          # colour against box overlap and keypoints in a frame-to-frame match
    velocity_frames: int = 10      # at most this many frames of velocity are extrapolated
    # A track lost this briefly and found within this many body heights of its prediction is held to
    # a looser colour gate: half hidden behind another, its colours are partly the other's.
    short_gap_frames: int = 15
    short_gap_centre: float = 0.3
    short_gap_appearance_distance: float = 0.55
    # A recent track's match that looks this much less like it than like a lost track is the lost one.
    appearance_margin: float = 0.2
    # Two tracks whose boxes overlap (IoU) and share a centre (in body heights) in this share of
    # their common frames follow one body (two boxers in a clinch: centres 0.4-0.5 heights apart).
    duplicate_iou: float = 0.4
    duplicate_centre: float = 0.2
    duplicate_share: float = 0.7


@dataclass
class _Track:
    key: int
    frames: list = field(default_factory=list)
    items: list = field(default_factory=list)     # the caller's detection handles, one per frame
    boxes: list = field(default_factory=list)
    keypoints: list = field(default_factory=list)
    appearance: np.ndarray | None = None
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(2))   # box centre, pixels per frame
    hits_in_row: int = 0
    confirmed: bool = False

    @property
    def last_frame(self) -> int:
        return self.frames[-1]

    def predict(self, frame: int, settings: TrackerSettings) -> np.ndarray:
        gap = min(frame - self.last_frame, settings.velocity_frames)
        cx, cy, w, h = _cxcywh(self.boxes[-1])
        cx, cy = np.array([cx, cy]) + gap * self.velocity
        w, h = max(w, 1.0), max(h, 1.0)
        return np.array([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2])


@dataclass
class TrackedPerson:
    track_id: int
    frames: np.ndarray       # (n,) frame indices with a detection
    items: list              # the caller's detection handle per frame


def _cxcywh(box: np.ndarray) -> np.ndarray:
    return np.array([(box[0] + box[2]) / 2, (box[1] + box[3]) / 2, box[2] - box[0], box[3] - box[1]])


def bhattacharyya(a: np.ndarray | None, b: np.ndarray | None) -> float:
    """0 = same colour distribution, 1 = disjoint; 0.5 when either is unknown."""
    if a is None or b is None or a.sum() <= 0 or b.sum() <= 0:
        return 0.5
    bc = np.sum(np.sqrt(a / a.sum() * b / b.sum()))
    return float(np.sqrt(max(0.0, 1.0 - bc)))


def greedy_pairs(cost: np.ndarray) -> list[tuple[int, int]]:
    """(row, column) pairs of feasible cost, cheapest first."""
    rows, cols = np.nonzero(cost < INFEASIBLE)
    order = np.argsort(cost[rows, cols], kind="stable")
    return [(int(rows[k]), int(cols[k])) for k in order]


class Tracker:
    def __init__(self, settings: TrackerSettings | None = None):
        self.settings = settings or TrackerSettings()
        self.tracks: list[_Track] = []
        self._next_key = 0

    def predicted_boxes(self, frame: int, max_missed: int = 15) -> list[np.ndarray]:
        """Where confirmed tracks seen in the last `max_missed` frames should be now."""
        return [box for box, _ in self.predicted_poses(frame, max_missed)]

    def predicted_poses(self, frame: int, max_missed: int = 15) -> list[tuple[np.ndarray, np.ndarray]]:
        """(box, keypoints) where tracks should be now: confirmed ones seen in the last `max_missed`
        frames, and tentative ones seen in the last frame (a person a finder saw once is looked for
        again, so it can be confirmed between the finder's frames). The last keypoints move with the
        box (they align a pose model's ROI on the person)."""
        out = []
        for t in self.tracks:
            gap = frame - t.last_frame
            if (t.confirmed and 0 < gap <= max_missed) or (not t.confirmed and gap == 1):
                box = t.predict(frame, self.settings)
                keypoints = t.keypoints[-1].copy()
                keypoints[:, :2] += _cxcywh(box)[:2] - _cxcywh(t.boxes[-1])[:2]
                out.append((box, keypoints))
        return out

    def update(self, frame: int, boxes: np.ndarray, keypoints: np.ndarray, appearance: list, items: list) -> None:
        """One frame's detections: boxes (N,4), keypoints (N,K,3), appearance vectors (or None), handles."""
        s = self.settings
        boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        n = len(boxes)
        alive = [t for t in self.tracks if (t.confirmed and frame - t.last_frame <= s.max_lost_frames)
                 or (not t.confirmed and frame - t.last_frame == 1)]
        recent = [t for t in alive if t.confirmed and frame - t.last_frame <= s.recent_frames]
        lost = [t for t in alive if t.confirmed and frame - t.last_frame > s.recent_frames]
        tentative = [t for t in alive if not t.confirmed]
        free = list(range(n))
        # The people seen just now first, then the tentative tracks, then the lost ones get what is
        # left. Two poses of one body started a tentative track beside the confirmed one, which took
        # that body from it the next frame and kept it (the crossing walkers' render, frames 82-83).
        for group, cost_fn in ((recent, self._recent_cost), (tentative, self._recent_cost), (lost, self._lost_cost)):
            if not group or not free:
                continue
            cost = np.array([[cost_fn(t, frame, boxes[d], keypoints[d], appearance[d]) for d in free]
                             for t in group])
            taken, matched = set(), set()
            for r, c in greedy_pairs(cost):
                d = free[c]
                if r in matched or d in taken:
                    continue
                if group is recent and self._looks_like_lost(group[r], lost, frame, boxes[d], keypoints[d],
                                                              appearance[d]):
                    continue
                self._add(group[r], frame, boxes[d], keypoints[d], appearance[d], items[d])
                taken.add(d)
                matched.add(r)
            free = [d for d in free if d not in taken]
        for d in free:
            track = _Track(self._next_key)
            self._next_key += 1
            self._add(track, frame, boxes[d], keypoints[d], appearance[d], items[d])
            self.tracks.append(track)
        # A tentative track missing a frame is gone (a ghost): it never reaches the output.
        self.tracks = [t for t in self.tracks if t.confirmed or t.last_frame == frame]

    def _recent_cost(self, t: _Track, frame, box, kp, app) -> float:
        pred = t.predict(frame, self.settings)
        h = pred[3] - pred[1]
        iou = float(box_iou(pred, box)[0, 0])
        centre = np.linalg.norm(_cxcywh(pred)[:2] - _cxcywh(box)[:2]) / max(h, 1.0)
        size = abs(np.log(max(box[3] - box[1], 1.0) / max(h, 1.0)))
        gap = frame - t.last_frame
        if (iou < 0.1 and centre > 0.45 + 0.15 * gap) or size > np.log(2.5):
            return INFEASIBLE
        shift = _cxcywh(pred)[:2] - _cxcywh(t.boxes[-1])[:2]
        moved = t.keypoints[-1].copy()
        moved[:, :2] += shift
        kp_d = keypoint_distance(moved, kp, h)
        # Where two people overlap, boxes and keypoints fit either: the colours decide, and a body
        # that looks unlike the track is not it, however well it overlaps.
        colour = bhattacharyya(t.appearance, app)
        if colour > self.settings.max_match_appearance_distance:
            return INFEASIBLE
        return (1 - iou) + min(kp_d, 1.0) + self.settings.appearance_weight * colour

    def _looks_like_lost(self, t: _Track, lost: list[_Track], frame, box, kp, app) -> bool:
        """The body a recent track would take looks unlike it, and clearly like a track lost a moment ago
        that could be there: it is that one, back (the one a track followed behind a group came out of
        it, and the track took the person beside him for 26 frames: crossing render, seed 1). Lost for
        longer, colours alone are too weak (a wide pose over two dancers read like one lost for 40 frames)."""
        s = self.settings
        mine = bhattacharyya(t.appearance, app)
        if mine <= s.max_appearance_distance:
            return False
        return any(frame - other.last_frame <= s.short_gap_frames
                   and bhattacharyya(other.appearance, app) < min(mine - s.appearance_margin, s.max_appearance_distance)
                   and self._lost_cost(other, frame, box, kp, app) < INFEASIBLE for other in lost)

    def _lost_cost(self, t: _Track, frame, box, kp, app, by_colour: bool = True) -> float:
        """by_colour=False: where and how large only (the colours are judged elsewhere, or not at all)."""
        s = self.settings
        gap = frame - t.last_frame
        pred = t.predict(frame, s)
        h = pred[3] - pred[1]
        centre = np.linalg.norm(_cxcywh(pred)[:2] - _cxcywh(box)[:2]) / max(h, 1.0)
        size = abs(np.log(max(box[3] - box[1], 1.0) / max(h, 1.0)))
        app_d = bhattacharyya(t.appearance, app)
        # The further a lost person could have gone, the more the match rests on appearance.
        reach = 0.6 + 0.08 * gap
        # A dancer came back from behind another at 0.46, right on her predicted box, and started a
        # new track; someone else in another shirt on the same spot reads about 0.6.
        near = gap <= s.short_gap_frames and centre <= s.short_gap_centre
        colour_gate = s.short_gap_appearance_distance if near else s.max_appearance_distance
        # Size may change a lot while lost (a pilot sits down in the harness, a runner comes closer).
        if centre > reach or size > np.log(2.0 + 0.02 * gap) or (by_colour and app_d > colour_gate):
            return INFEASIBLE
        return 1.0 + centre / reach + 2.0 * app_d

    def _add(self, t: _Track, frame, box, kp, app, item) -> None:
        if t.frames:
            gap = frame - t.last_frame
            step = (_cxcywh(box)[:2] - _cxcywh(t.boxes[-1])[:2]) / gap
            t.velocity = step if len(t.frames) == 1 else 0.5 * t.velocity + 0.5 * step
            if gap > 1:
                t.velocity = np.zeros(2) if gap > self.settings.velocity_frames else t.velocity
            t.hits_in_row = t.hits_in_row + 1 if gap == 1 else 1
        else:
            t.hits_in_row = 1
        t.frames.append(frame)
        t.boxes.append(np.asarray(box, dtype=np.float64))
        t.keypoints.append(np.asarray(kp, dtype=np.float64))
        t.items.append(item)
        if app is not None:
            app = np.asarray(app, dtype=np.float64)
            t.appearance = app if t.appearance is None else 0.9 * t.appearance + 0.1 * app
        if t.hits_in_row >= self.settings.min_hits:
            t.confirmed = True

    def finish(self) -> list[TrackedPerson]:
        """Confirmed tracks with enough detections, duplicates joined, numbered 0.. by first frame."""
        s = self.settings
        kept = self._stitch(join_duplicates([t for t in self.tracks if t.confirmed], s))
        kept = [t for t in kept if len(t.frames) >= s.min_track_frames]
        kept.sort(key=lambda t: (t.frames[0], t.key))
        return [TrackedPerson(k, np.array(t.frames), list(t.items)) for k, t in enumerate(kept)]

    def _stitch(self, tracks: list[_Track]) -> list[_Track]:
        """A track that starts after another was lost, where that one would have been found again (the
        lost-track gates and cost, against the later track's first box and its colours over all its
        frames), continues it: after its end, or inside a gap of it. Half behind someone, a walker came
        back with colours mixed with the other's and started a track of his own before they cleared
        (leave-return render); in a group of three, one was found again by his old track a frame after a
        new one had followed him for 25 frames (crossing render)."""
        out: list[_Track] = []
        for b in sorted(tracks, key=lambda t: (t.frames[0], t.key)):
            costs = [self._continuation_cost(a, b) for a in out]
            if not costs or min(costs) >= INFEASIBLE:
                out.append(b)
                continue
            a = out[int(np.argmin(costs))]
            have = set(a.frames)
            rows = sorted([*zip(a.frames, a.boxes, a.keypoints, a.items)]
                          + [r for r in zip(b.frames, b.boxes, b.keypoints, b.items) if r[0] not in have],
                          key=lambda r: r[0])
            a.frames, a.boxes, a.keypoints, a.items = (list(c) for c in zip(*rows))
            if b.appearance is not None:
                a.appearance = b.appearance if a.appearance is None else 0.5 * (a.appearance + b.appearance)
        return out

    def _continuation_cost(self, a: _Track, b: _Track) -> float:
        """How well `b` continues `a` (INFEASIBLE: not at all). `b` starts where `a`, lost, would be found
        again: by place, size and colour; or, where `a` is back where `b` ends, by place and size alone
        (a track that bridges a gap at both ends is that person, whatever a mixed view did to the colours)."""
        before = _state_before(a, b, self.settings)
        if before is None:
            return INFEASIBLE
        first = (b.frames[0], b.boxes[0], b.keypoints[0], b.appearance)
        cost = self._lost_cost(before, *first)
        if cost < INFEASIBLE or not self._back_where_ends(a, b):
            return cost
        return self._lost_cost(before, *first, by_colour=False)

    def _back_where_ends(self, a: _Track, b: _Track) -> bool:
        """`a` is seen again within a short gap after `b`'s last frame (or on its last frames), near `b`'s
        last box."""
        frames = np.asarray(a.frames)
        later = np.flatnonzero(frames > b.frames[0])
        if len(later) == 0:
            return False
        i = later[0]
        gap = max(int(frames[i]) - b.frames[-1], 0)
        if gap > self.settings.short_gap_frames:
            return False
        last = b.boxes[-1]
        height = max(last[3] - last[1], 1.0)
        return np.linalg.norm(_cxcywh(a.boxes[i])[:2] - _cxcywh(last)[:2]) / height <= 0.6 + 0.08 * gap


GAP_OVERLAP_FRAMES = 5    # frames at a gap's end where both tracks may run (on one body where both have it)


def _state_before(a: _Track, b: _Track, settings: TrackerSettings) -> _Track | None:
    """`a` as it was when lost before `b` began, if `b` can continue it: `a` was seen before `b`'s first
    frame and not during `b`, except in its last few frames, on the same body where both have one (the
    old track back a moment before the new one ends). None otherwise."""
    frames = np.asarray(a.frames)
    before = np.flatnonzero(frames < b.frames[0])
    if len(before) == 0 or frames[before[-1]] < b.frames[0] - settings.max_lost_frames:
        return None
    during = np.flatnonzero((frames >= b.frames[0]) & (frames <= b.frames[-1]))
    if len(during) and b.frames[-1] - frames[during[0]] >= GAP_OVERLAP_FRAMES:
        return None
    where_b = {f: j for j, f in enumerate(b.frames)}
    for i in during:
        j = where_b.get(int(frames[i]))
        if j is not None and box_iou(a.boxes[i], b.boxes[j])[0, 0] <= settings.duplicate_iou:
            return None
    n = before[-1] + 1
    # The velocity then is not kept: a track lost for long is predicted where it was.
    return _Track(a.key, a.frames[:n], a.items[:n], a.boxes[:n], a.keypoints[:n], a.appearance)


def join_duplicates(tracks: list[_Track], settings: TrackerSettings) -> list[_Track]:
    """Two tracks on one body at the same time (two poses of a crouching player that the detector
    did not merge start a second track) become one: the longer keeps its frames, and the shorter
    gives the frames the longer lacks. Tracks that share fewer than 3 frames are left apart."""
    tracks = sorted(tracks, key=lambda t: -len(t.frames))
    kept: list[_Track] = []
    for t in tracks:
        host = next((k for k in kept if _same_body(k, t, settings)), None)
        if host is None:
            kept.append(t)
            continue
        have = set(host.frames)
        rows = sorted([(f, b, kp, item) for f, b, kp, item in zip(host.frames, host.boxes, host.keypoints, host.items)]
                      + [(f, b, kp, item) for f, b, kp, item in zip(t.frames, t.boxes, t.keypoints, t.items)
                         if f not in have], key=lambda r: r[0])
        host.frames, host.boxes, host.keypoints, host.items = (list(c) for c in zip(*rows))
    return kept


def _same_body(a: _Track, b: _Track, settings: TrackerSettings) -> bool:
    where_a = {f: i for i, f in enumerate(a.frames)}
    common = [(where_a[f], j) for j, f in enumerate(b.frames) if f in where_a]
    if len(common) < 3:
        return False
    same = []
    for i, j in common:
        box_a, box_b = a.boxes[i], b.boxes[j]
        height = max(box_a[3] - box_a[1], box_b[3] - box_b[1], 1.0)
        centre = np.linalg.norm(_cxcywh(box_a)[:2] - _cxcywh(box_b)[:2]) / height
        same.append(float(box_iou(box_a, box_b)[0, 0]) > settings.duplicate_iou and centre < settings.duplicate_centre)
    return float(np.mean(same)) >= settings.duplicate_share
