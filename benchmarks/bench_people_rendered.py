"""The people stage against a rendered scene's ground truth (per-person masks in gt.npz).

Per ground-truth person: frames visible, frames covered by its main track (with a pose, and also
counting the track's short gaps that have this person at both ends), the tracks that hold it
(fragmentation), identity switches (a track moving from one person to another), and the IoU of the
track's own mask with the rendered mask. Not a test.

    .venv/bin/python -m tram_engine synth --out /tmp/crossing --preset crossing --people 3
    .venv/bin/python benchmarks/bench_people_rendered.py /tmp/crossing
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import cv2
import numpy as np

MIN_VISIBLE_PIXELS = 400    # a person with fewer rendered pixels is not counted as visible
MATCH_IOU = 0.3             # a track's frame belongs to the person its mask overlaps this well
SUSTAINED = 5               # frames on another person that make a switch more than a flicker at an overlap
MOSTLY_SEEN = 0.5           # share of a person's joints not hidden by someone else that counts as mostly seen
BRIDGE_FRAMES = 15          # a track's gap this short, on one person at both ends, holds that person through it


def joints_seen(gt) -> np.ndarray:
    """(P,F): share of each person's 24 joints whose pixel shows that person in the rendered mask (a joint
    behind another person, or outside the picture, is not seen): what a keypoint model can go by."""
    masks = gt.masks
    F, h, w = masks.shape
    sx, sy = w / gt.image_size[0], h / gt.image_size[1]
    out = np.zeros((len(gt.heights), F))
    for k in range(len(gt.heights)):
        for f in range(F):
            uv = gt.project(gt.joints_world[k, f], f) * [sx, sy]
            u, v = np.round(uv).astype(int).T
            inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
            own = np.zeros(len(u), bool)
            for du in (-1, 0, 1):        # a joint on the silhouette's edge still counts
                for dv in (-1, 0, 1):
                    uu, vv = np.clip(u + du, 0, w - 1), np.clip(v + dv, 0, h - 1)
                    own |= inside & (masks[f, vv, uu] == k + 1)
            out[k, f] = own.mean()
    return out


def bridged(owner: np.ndarray, k: int, most: int = BRIDGE_FRAMES) -> np.ndarray:
    """(F,) bool: frames in a gap of the track of at most `most` frames whose detected frames on
    either side both show person k (the track holds k through an occlusion, with no pose there)."""
    out = np.zeros(len(owner), bool)
    seen = np.flatnonzero(owner >= 0)
    for a, b in zip(seen[:-1], seen[1:]):
        if 1 < b - a <= most + 1 and owner[a] == k and owner[b] == k:
            out[a + 1:b] = True
    return out


def evaluate(gt, people) -> tuple[list[dict], dict]:
    masks = gt.masks                      # 0 background, k = person k (1-based)
    levels = np.arange(1, len(gt.heights) + 1)
    F = len(masks)
    P = len(levels)
    owner = {t.track_id: np.full(F, -1) for t in people.tracks}
    iou = {t.track_id: np.zeros(F) for t in people.tracks}
    for f in range(F):
        truth = [masks[f] == lv for lv in levels]
        for t in people.tracks:
            if not t.detected[f - t.start]:
                continue
            mine = t.mask(f)
            if mine is None:
                continue
            mine = cv2.resize(mine, masks.shape[2:0:-1], interpolation=cv2.INTER_NEAREST) > 0
            scores = [np.logical_and(mine, g).sum() / max(np.logical_or(mine, g).sum(), 1) for g in truth]
            best = int(np.argmax(scores))
            if scores[best] >= MATCH_IOU:
                owner[t.track_id][f], iou[t.track_id][f] = best, scores[best]
    rows = []
    seen = joints_seen(gt)
    for k in range(P):
        visible = (masks == levels[k]).reshape(F, -1).sum(1) >= MIN_VISIBLE_PIXELS
        holders = {tid: int(((o == k) & visible).sum()) for tid, o in owner.items() if ((o == k) & visible).any()}
        main = max(holders, key=holders.get) if holders else None
        covered = holders.get(main, 0)
        mostly = visible & (seen[k] >= MOSTLY_SEEN)
        covered_mostly = int(((owner[main] == k) & mostly).sum()) if main is not None else 0
        ious = iou[main][(owner[main] == k) & visible] if main is not None else np.zeros(0)
        held = int((bridged(owner[main], k) & visible).sum()) if main is not None else 0
        rows.append({"person": k + 1, "visible": int(visible.sum()), "track": main, "covered": covered,
                     "coverage": covered / max(int(visible.sum()), 1), "tracks_holding": len(holders),
                     "coverage_bridged": (covered + held) / max(int(visible.sum()), 1),
                     "mostly_seen": int(mostly.sum()),
                     "coverage_mostly_seen": covered_mostly / max(int(mostly.sum()), 1),
                     "mask_iou": float(ious.mean()) if len(ious) else 0.0})
    switches = sustained = 0
    for o in owner.values():
        seq = o[o >= 0]
        changes = np.flatnonzero(seq[1:] != seq[:-1]) + 1
        switches += len(changes)
        # A switch that holds: the track stays on the other person for SUSTAINED frames.
        sustained += sum(1 for c in changes if len(seq[c:c + SUSTAINED]) == SUSTAINED
                         and (seq[c:c + SUSTAINED] == seq[c]).all())
    return rows, {"tracks": len(people.tracks), "identity_switches": switches, "sustained_switches": sustained}


def detector_recall(gt, label_dir: Path) -> list[int]:
    """Per person: frames where any pose's own mask (tracked or not) matches it, the detector's ceiling."""
    P = len(gt.heights)
    hits = np.zeros(P, int)
    for f in range(len(gt.masks)):
        labels = cv2.imread(str(label_dir / f"{f:06d}.png"), cv2.IMREAD_GRAYSCALE)
        labels = cv2.resize(labels, gt.masks.shape[2:0:-1], interpolation=cv2.INTER_NEAREST)
        found = set()
        for value in np.unique(labels[labels > 0]):
            mine = labels == value
            scores = [np.logical_and(mine, gt.masks[f] == k + 1).sum()
                      / max(np.logical_or(mine, gt.masks[f] == k + 1).sum(), 1) for k in range(P)]
            if max(scores) >= MATCH_IOU:
                found.add(int(np.argmax(scores)))
        for k in found:
            hits[k] += 1
    return hits.tolist()


def main():
    from tram_engine.people import detect_people
    from tram_engine.synth import load_ground_truth

    parser = argparse.ArgumentParser()
    parser.add_argument("scene", help="a `tram synth` scene folder")
    args = parser.parse_args()
    gt = load_ground_truth(args.scene)
    import tram_engine.video as video

    source = video.open_frames(gt.video)
    with tempfile.TemporaryDirectory() as tmp:
        people = detect_people((img for _, img in source.frames()), tmp, (source.width, source.height),
                               fps=source.fps)
        rows, summary = evaluate(gt, people)
        rows_detector = detector_recall(gt, Path(tmp) / "labels")
    for r, hits in zip(rows, rows_detector):
        r["detected"] = hits
    print(f"{Path(args.scene).name}: {summary['tracks']} tracks, {summary['identity_switches']} identity switches "
          f"({summary['sustained_switches']} held for {SUSTAINED}+ frames)")
    print(f"{'person':>6} {'visible':>7} {'detected':>8} {'track':>5} {'covered':>7} {'coverage':>8} {'tracks':>6} "
          f"{'mask IoU':>8} {'mostly seen':>11} {'coverage there':>14} {'with gaps':>9}")
    for r in rows:
        print(f"{r['person']:>6} {r['visible']:>7} {r['detected']:>8} {str(r['track']):>5} {r['covered']:>7} "
              f"{r['coverage']:>8.1%} {r['tracks_holding']:>6} {r['mask_iou']:>8.3f} {r['mostly_seen']:>11} "
              f"{r['coverage_mostly_seen']:>14.1%} {r['coverage_bridged']:>9.1%}")
    print(f"(mostly seen: at least {MOSTLY_SEEN:.0%} of the person's joints show in the rendered mask; with gaps: "
          f"also the frames of the track's gaps of at most {BRIDGE_FRAMES} frames that have this person at both ends)")


if __name__ == "__main__":
    main()
