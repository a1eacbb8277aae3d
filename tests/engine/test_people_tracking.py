"""The people tracker on made-up detections: identities through crossings, gaps and exits."""

import numpy as np
import pytest

from tram_engine.people.base import People, PeopleTrack, load_people, save_people
from tram_engine.people.select import parse_people_choice, select_people
from tram_engine.people.track import Tracker, TrackerSettings

LAYOUT = np.random.default_rng(7).uniform(0.1, 0.9, (33, 2))   # where the keypoints sit inside a box


def _person(cx, cy, h=200.0):
    box = np.array([cx - 0.2 * h, cy - 0.5 * h, cx + 0.2 * h, cy + 0.5 * h])
    kp = np.column_stack([box[0] + LAYOUT[:, 0] * (box[2] - box[0]), box[1] + LAYOUT[:, 1] * h, np.full(33, 0.9)])
    return box, kp


def _colour(k, bins=48):
    hist = np.full(bins, 0.05)
    hist[(7 * k) % bins: (7 * k) % bins + 4] = 1.0
    return hist / hist.sum()


def _run(scene, frames, settings=None):
    """scene(frame) -> list of (person id, cx, cy, h); the tracker sees them in shuffled order."""
    tracker = Tracker(settings or TrackerSettings())
    rng = np.random.default_rng(0)
    for f in range(frames):
        people = scene(f)
        order = rng.permutation(len(people))
        boxes, kps, apps, items = [], [], [], []
        for i in order:
            pid, cx, cy, h = people[i]
            box, kp = _person(cx, cy, h)
            boxes.append(box), kps.append(kp), apps.append(_colour(pid)), items.append((f, pid))
        tracker.update(f, np.array(boxes).reshape(-1, 4), np.array(kps).reshape(-1, 33, 3), apps, items)
    return tracker.finish()


def _identities(tracks):
    """track id -> the set of true person ids it holds, and its frame count."""
    return {t.track_id: ({pid for _, pid in t.items}, len(t.frames)) for t in tracks}


def test_two_people_crossing_keep_their_identities():
    # A walks right, B walks left on the same line; B is hidden behind A for 6 frames at the crossing.
    def scene(f):
        a = (0, 100 + 8 * f, 300, 200)
        b = (1, 900 - 8 * f, 305, 190)
        return [a] if 47 <= f < 53 else [a, b]

    ids = _identities(_run(scene, 100))
    assert sorted(ids.values(), key=lambda v: min(v[0])) == [({0}, 100), ({1}, 94)]


def test_occlusion_gap_is_bridged():
    def scene(f):
        return [] if 30 <= f < 55 else [(0, 200 + 3 * f, 300, 200)]

    tracks = _run(scene, 90)
    assert len(tracks) == 1 and len(tracks[0].frames) == 65


def test_person_leaving_and_coming_back_is_reidentified_by_appearance():
    # A leaves on the right at frame 40 and comes back on the right 2 s later; B stays all along.
    def scene(f):
        people = [(1, 200, 300, 180)]
        if f < 40:
            people.append((0, 500 + 10 * f, 300, 200))
        elif f >= 100:
            people.append((0, 900 - 5 * (f - 100), 300, 210))
        return people

    ids = _identities(_run(scene, 160))
    assert sorted(ids.values(), key=lambda v: min(v[0])) == [({0}, 100), ({1}, 160)]


def test_newcomer_with_other_colours_gets_a_new_identity():
    def scene(f):
        return [(0, 300, 300, 200)] if f < 40 else [(2, 310, 300, 200)] if f >= 50 else []

    ids = _identities(_run(scene, 90))
    assert sorted(ids.values(), key=lambda v: min(v[0])) == [({0}, 40), ({2}, 40)]


def test_a_person_back_on_her_predicted_box_after_a_short_occlusion_keeps_her_track():
    # Hidden for 6 frames behind someone, she comes back where she was going, her torso's colours
    # still half the occluder's (0.48 from her own): the same person, not a newcomer. The same
    # colours on someone 2 s later, or far from where she was, would be someone else.
    half_hidden = 0.2 * _colour(0) + 0.8 * _colour(2)
    tracker = Tracker(TrackerSettings())
    for f in range(90):
        if 40 <= f < 46:
            tracker.update(f, np.zeros((0, 4)), np.zeros((0, 33, 3)), [], [])
            continue
        box, kp = _person(300 + 2 * f, 300, 200)
        tracker.update(f, box[None], kp[None], [_colour(0) if f < 40 else half_hidden], [(f, 0)])
    ids = _identities(tracker.finish())
    assert list(ids.values()) == [({0}, 84)]


def test_someone_else_in_the_same_place_next_frame_is_not_the_track():
    # A steps behind B in one frame (a crossing): B's box and keypoints fit A's track, its colours
    # (a red shirt against a blue one) do not.
    def shirt(first_bin):
        hist = np.full(48, 0.001)
        hist[first_bin:first_bin + 4] = 1.0
        return hist / hist.sum()

    tracker = Tracker(TrackerSettings())
    for f in range(80):
        pid, cx = (0, 300) if f < 40 else (2, 305)
        box, kp = _person(cx, 300, 200)
        tracker.update(f, box[None], kp[None], [shirt(0 if pid == 0 else 24)], [(f, pid)])
    ids = _identities(tracker.finish())
    assert sorted(ids.values(), key=lambda v: min(v[0])) == [({0}, 40), ({2}, 40)]


def test_a_second_pose_on_one_body_joins_its_track():
    # Frames 30-69: the detector gives two poses of person 0 (a crouch it did not merge); from
    # frame 60 only the second one. One body, so one track over all 100 frames.
    def scene(f):
        people = [(0, 300 + 2 * f, 300, 200)] if f < 60 else []
        if f >= 30:
            people.append((0, 312 + 2 * f, 308, 215))
        return people

    ids = _identities(_run(scene, 100))
    assert list(ids.values()) == [({0}, 100)]


def test_a_tentative_track_does_not_take_a_known_persons_body():
    # Frame 30 gives person 0 twice (the second pose 25 px aside starts a tentative track); from frame
    # 31 on, the one pose sits where the second was, nearer the tentative track than the known one.
    # Known people are matched first: one track over all 60 frames (the tentative one dies).
    def scene(f):
        people = [(0, 300 + 2 * f + (25 if f > 30 else 0), 300, 200)]
        if f == 30:
            people.append((0, 325 + 2 * f, 300, 200))
        return people

    ids = _identities(_run(scene, 60))
    assert list(ids.values()) == [({0}, 60)]


def test_a_person_back_with_mixed_colours_continues_his_track():
    # Person 0 walks, is hidden for frames 30-39, and comes back half behind someone: for 5 frames his
    # colours are mixed with the other's (too far for the lost track's gate), so a new track starts.
    # From frame 45 his own colours show again. One person, one track over all his frames.
    mixed = 0.05 * _colour(0) + 0.95 * _colour(3)       # the one in front fills his torso
    tracker = Tracker(TrackerSettings())
    frames = [f for f in range(80) if not 30 <= f < 40]
    for f in frames:
        box, kp = _person(300 + 3 * f, 300)
        tracker.update(f, box[None], kp[None], [mixed if 40 <= f < 45 else _colour(0)], [f])
    tracks = tracker.finish()
    assert [t.items for t in tracks] == [frames]


def test_a_track_that_fills_anothers_gap_continues_it():
    # As above, he comes back with mixed colours and a new track follows him. At frame 65 a second pose of
    # him brings his old track back (a frame of overlap on one body), and the old track goes on from there:
    # the new track fills the old one's gap, and he is one track over all his frames.
    mixed = 0.05 * _colour(0) + 0.95 * _colour(3)
    tracker = Tracker(TrackerSettings())
    frames = [f for f in range(90) if not 30 <= f < 40]
    for f in frames:
        box, kp = _person(300 + 3 * f, 300)
        colour = mixed if 40 <= f < 45 else _colour(0)
        if f == 65:
            tracker.update(f, np.stack([box, box + 2.0]), np.stack([kp, kp + [2.0, 2.0, 0.0]]), [colour, colour],
                           [(f, 0), (f, 1)])
        else:
            tracker.update(f, box[None], kp[None], [colour], [(f, 0)])
    tracks = tracker.finish()
    assert len(tracks) == 1
    assert list(tracks[0].frames) == frames and len(tracks[0].items) == len(frames)


def test_two_people_in_a_clinch_stay_two_tracks():
    # Boxers face to face for 60 frames: boxes overlap (IoU about 0.3), centres 0.45 heights apart.
    def scene(f):
        return [(0, 400, 300, 200), (1, 490, 300, 200)]

    ids = _identities(_run(scene, 60))
    assert sorted(ids.values(), key=lambda v: min(v[0])) == [({0}, 60), ({1}, 60)]


def test_ghosts_and_short_tracks_are_dropped():
    def scene(f):
        people = [(0, 300, 300, 200)]
        if 10 <= f < 15:           # five frames: a ghost
            people.append((3, 800, 200, 150))
        if f % 2 == 0:             # flickers every other frame: never confirmed
            people.append((4, 600, 250, 150))
        return people

    ids = _identities(_run(scene, 60))
    assert list(ids.values()) == [({0}, 60)]


def _track(track_id, frames, height, num_frames=100, image_height=720):
    detected = np.zeros(num_frames, bool)
    detected[frames] = True
    boxes = np.zeros((num_frames, 4))
    boxes[detected] = [0, 0, height / 2, height]
    zeros = np.zeros((num_frames, 33, 3))
    return PeopleTrack(track_id, 0, detected, zeros, zeros.copy(), boxes, (1280, image_height))


def test_people_choice_and_max_people():
    tracks = [_track(0, slice(0, 50), 200), _track(1, slice(0, 100), 300), _track(2, slice(0, 10), 100),
              _track(3, slice(0, 100), 150), _track(4, slice(20, 40), 400)]
    # prominence = sum of box heights: 1 (30000), 3 (15000), 0 (10000), 4 (8000), 2 (1000)
    kept, warnings = select_people(tracks, "all", max_people=3)
    assert [t.track_id for t in kept] == [1, 3, 0]
    assert len(warnings) == 1 and "5 people were tracked" in warnings[0] and "2 were left out" in warnings[0]
    assert [t.track_id for t in select_people(tracks, "main")[0]] == [1]
    assert [t.track_id for t in select_people(tracks, 2)[0]] == [1, 3]
    assert select_people(tracks, "all")[1] == []
    assert parse_people_choice("MAIN") == "main" and parse_people_choice("3") == 3
    for bad in ("0", "-2", "some"):
        with pytest.raises(ValueError, match="--people"):
            parse_people_choice(bad)


def test_people_file_round_trip_and_per_person_masks(tmp_path):
    import cv2

    labels = np.zeros((36, 64), np.uint8)
    labels[:, :20], labels[:, 40:] = 1, 2
    cv2.imwrite(str(tmp_path / "000005.png"), labels)
    a, b = _track(4, [5], 100, num_frames=10), _track(9, [5], 100, num_frames=10)
    a.mask_dir = b.mask_dir = str(tmp_path)
    a.mask_label, b.mask_label = np.full(10, 2, np.uint8), np.full(10, 1, np.uint8)
    save_people(People([a, b], 0, 10, (1280, 720), str(tmp_path), stats={"passes": {"full": 10}}),
                tmp_path / "people.npz")
    back = load_people(tmp_path / "people.npz")
    assert [t.track_id for t in back.tracks] == [4, 9] and back.stats == {"passes": {"full": 10}}
    np.testing.assert_array_equal(back.tracks[0].detected, a.detected)
    assert (back.tracks[0].mask(5) > 0).sum() == 36 * 24 and (back.tracks[1].mask(5) > 0).sum() == 36 * 20
    assert not (back.tracks[0].mask(5) & back.tracks[1].mask(5)).any()
    (tmp_path / "junk.npz").write_bytes(b"nope")
    with pytest.raises(ValueError, match="junk.npz: not a people file"):
        load_people(tmp_path / "junk.npz")


def test_lost_person_found_again_at_another_size():
    # A pilot sits down in the harness while hidden: back 8 frames later at half the height.
    def scene(f):
        if f < 40:
            return [(0, 300 + 2 * f, 300, 200)]
        return [] if f < 48 else [(0, 400, 330, 100)]

    tracks = _run(scene, 80)
    assert len(tracks) == 1 and len(tracks[0].frames) == 72


def test_a_track_lost_a_moment_does_not_take_the_body_another_track_fits_better():
    """Rugby clip, frame 45: the ball carrier's track, lost for 3 frames, could take the player beside
    him, whose own track fits that body far better, but only if that track then takes a newcomer at
    the edge of its gate. Matching the closest pairs first leaves the lost track waiting and gives the
    newcomer a track of his own; a minimum-cost assignment that matches as many tracks as it can
    moves both identities."""
    from tram_engine.people.track import bhattacharyya

    carrier, player, newcomer = np.array([1.0, 0, 0, 0]), np.array([0.3, 0.7, 0, 0]), np.array([0, 0.5, 0.5, 0])
    assert bhattacharyya(carrier, player) < 0.7 and bhattacharyya(carrier, newcomer) > 0.7   # the gates
    tracker = Tracker()
    for f in range(10):
        boxes, kps, apps, items = [], [], [], []
        for who, cx, app in (("player", 100 + 10 * f, player), ("carrier", 270, carrier)):
            if who == "carrier" and f >= 8:
                continue        # bent over the ball: no pose for frames 8 and 9
            box, kp = _person(cx, 300)
            boxes.append(box), kps.append(kp), apps.append(app), items.append((f, who))
        tracker.update(f, np.array(boxes), np.array(kps), apps, items)
    (b_player, k_player), (b_new, k_new) = _person(210, 300), _person(130, 300)
    tracker.update(10, np.array([b_player, b_new]), np.array([k_player, k_new]), [player, newcomer],
                   [(10, "player"), (10, "newcomer")])
    last = {t.items[0][1]: t.items[-1] for t in tracker.tracks}
    assert last["player"] == (10, "player")
    assert last["carrier"] == (7, "carrier")
    assert last["newcomer"] == (10, "newcomer")
