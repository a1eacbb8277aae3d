"""The keyframes' COLMAP map: the focal search, the checks of a map and the mapper fallback, on a
stand-in map whose mapping results are set by each test."""

import numpy as np
import pytest


class _FakeMap:
    """Stands in for the keyframe map: each start's mapping converges to `converge(start, keyframes,
    mapper)` = (focal, reprojection error, keyframes registered or None for all), and every call is
    recorded."""

    class _Rec:
        def __init__(self, focal, err, n, centres=()):
            self.cameras = {1: type("Cam", (), {"params": [focal, 160.5, 90.5]})()}
            self.err, self.n = err, n
            self.images = {i: _PosedImage(f, c) for i, (f, c) in enumerate(centres)}

        def num_reg_images(self):
            return self.n

        def compute_mean_reprojection_error(self):
            return self.err

    def __init__(self, converge, keyframes=80):
        self.converge, self.calls = converge, []
        self.keyframes = [f"{i:06d}.jpg" for i in range(keyframes)]

    def map(self, K, refine_focal=False, seed=None, keyframes=None, mapper="global"):
        self.calls.append((K[0], keyframes, mapper))
        focal, err, *more = self.converge(K[0], keyframes, mapper)
        n = more[0] if more and more[0] is not None else (len(keyframes) if keyframes is not None
                                                          else len(self.keyframes))
        return self._Rec(focal, err, n, more[1] if len(more) > 1 else ())


class _PosedImage:
    """A registered image as pycolmap shows it: name, has_pose, cam_from_world()."""

    def __init__(self, frame, centre, rotation=np.eye(3)):
        self.name, self.has_pose = f"{frame:06d}.jpg", True
        R = np.asarray(rotation)
        self._T = type("T", (), {"rotation": type("Rot", (), {"matrix": lambda _: R})(),
                                 "translation": -R @ np.asarray(centre, dtype=float)})()

    def cam_from_world(self):
        return self._T


def _walk(frames, jump_after=None, jump=0.0):
    """Keyframe centres of a camera walking at a varying speed (uneven keyframe spacing), optionally
    displaced by `jump` metres from the keyframe after `jump_after` on."""
    out, x = [], 0.0
    for i, f in enumerate(frames):
        if i:
            x += 0.01 * (1 + 0.3 * np.sin(f / 20)) * (f - frames[i - 1])
        out.append((f, [x + (jump if jump_after is not None and i > jump_after else 0.0), 0.02 * np.sin(f / 9), 0]))
    return out


def test_focal_search_maps_a_matched_subset_and_stops_at_a_good_start():
    from tram_engine.camera import keyframe_map

    names = [f"{i:06d}.jpg" for i in range(0, 240, 3)]           # 80 keyframes
    kmap = _FakeMap(lambda start, kf, mapper: (500.0, 0.3))
    focal, trials, full = keyframe_map.search_focal(kmap, (320, 180), names)
    [(first, subset, _)] = kmap.calls                              # one start was enough
    assert first == pytest.approx(keyframe_map.FOCAL_STARTS[0] * 320)
    assert len(subset) <= keyframe_map.SEARCH_KEYFRAMES and subset == names[::4]   # a power-of-two stride
    assert focal == 500.0 and len(trials) == 1 and full is None     # the caller maps all keyframes


def test_focal_search_passes_over_an_implausible_focal():
    from tram_engine.camera import keyframe_map

    names = [f"{i:06d}.jpg" for i in range(20)]
    runaway = keyframe_map.FOCAL_STARTS[0] * 320
    kmap = _FakeMap(lambda start, kf, mapper: (25 * 320.0, 0.2) if start == runaway else (300.0, 0.3))
    focal, trials, _ = keyframe_map.search_focal(kmap, (320, 180), names)
    assert focal == 300.0 and trials[0][1] == 25 * 320.0           # a lower error, but no lens is that long


def test_focal_search_goes_on_past_a_stalled_start():
    from tram_engine.camera import keyframe_map

    names = [f"{i:06d}.jpg" for i in range(40)]
    stalled = keyframe_map.FOCAL_STARTS[0] * 320
    kmap = _FakeMap(lambda start, kf, mapper: (0.7 * start, 1.1) if start == stalled else (400.0, 0.35))
    focal, trials, _ = keyframe_map.search_focal(kmap, (320, 180), names)
    assert [t[0] for t in trials[:2]] == pytest.approx([stalled, keyframe_map.FOCAL_STARTS[1] * 320])
    assert focal == 400.0
    _, every, full = keyframe_map.search_focal(_FakeMap(lambda s, kf, mapper: (400.0, 0.35)), (320, 180), names,
                                       all_starts=True, max_keyframes=None)
    assert full is not None and full.n == 80                        # every keyframe: that map is the result
    assert len(every) == len(keyframe_map.FOCAL_STARTS)                     # the benchmark's baseline: no early stop


def test_path_jump_flags_a_split_map_not_a_changing_speed():
    from tram_engine.camera import keyframe_map

    frames = [0, 4, 9, 12, 20, 27, 31, 40, 44, 52, 60, 63, 70]
    steady = _FakeMap._Rec(400.0, 0.3, 13, _walk(frames))
    assert 0.5 < keyframe_map.path_jump(steady) < 1.6
    # a person standing still then walking off: slow steps next to fast ones are no jump
    start_stop = _FakeMap._Rec(400.0, 0.3, 13, [(f, [0.0 if f < 30 else 0.01 * (f - 30), 0, 0]) for f in frames])
    assert keyframe_map.path_jump(start_stop) <= keyframe_map.PATH_JUMP_RATIO
    split = _FakeMap._Rec(400.0, 0.3, 13, _walk(frames, 6, 0.5))      # 0.5 m more on a 0.09 m step
    assert keyframe_map.path_jump(split) > keyframe_map.PATH_JUMP_RATIO
    assert keyframe_map.path_jump(_FakeMap._Rec(400.0, 0.3, 3, _walk(frames[:3]))) == 0.0


def test_keyframes_map_globally_and_fall_back_to_incremental_when_that_looks_wrong():
    from tram_engine.camera import keyframe_map

    K = [400, 400, 160, 90]
    good = _FakeMap(lambda s, kf, mapper: (400.0, 0.65))                       # real video's error level
    rec, used, maps, reference = keyframe_map.map_keyframes(good, K)
    assert used == "global" and [c[2] for c in good.calls] == ["global"] and maps == 1   # a sound map is final
    assert reference == 0.65
    # a global map with an error no sound map has: the incremental one is kept when it is sound
    bad_global = _FakeMap(lambda s, kf, mapper: (400.0, 2.0 if mapper == "global" else 0.3))
    rec, used, maps, _ = keyframe_map.map_keyframes(bad_global, K)
    assert used == "incremental" and rec.err == 0.3 and maps == 2
    # both wrong: the mappers take turns up to the limit, and the better map is kept
    both_bad = _FakeMap(lambda s, kf, mapper: (400.0, 1.6 if mapper == "global" else 1.8))
    _, used, maps, _ = keyframe_map.map_keyframes(both_bad, K)
    assert used == "global" and maps == keyframe_map.MAP_ATTEMPTS
    assert [c[2] for c in both_bad.calls] == ["global", "incremental"] * (keyframe_map.MAP_ATTEMPTS // 2)
    # too few keyframes in the global map outweighs a complete incremental one
    partial = _FakeMap(lambda s, kf, mapper: (400.0, 0.3, 50) if mapper == "global" else (400.0, 0.8))
    assert keyframe_map.map_keyframes(partial, K)[1] == "incremental"
    # a global map that jumps along the path: a sound incremental map replaces it, but one that
    # reprojects far worse than the global map of the same keyframes is bent, and tried again
    frames = [0, 4, 9, 12, 20, 27, 31, 40, 44, 52, 60, 63, 70]

    def jumping(incremental_error):
        return _FakeMap(lambda s, kf, mapper: (400.0, 0.4, 13, _walk(frames, 6, 0.5)) if mapper == "global"
                        else (400.0, incremental_error, 13, _walk(frames)), keyframes=13)

    assert keyframe_map.map_keyframes(jumping(0.45), K)[1:3] == ("incremental", 2)
    assert keyframe_map.map_keyframes(jumping(0.9), K)[2] == keyframe_map.MAP_ATTEMPTS
    # the incremental mapper alone, when asked for
    only = _FakeMap(lambda s, kf, mapper: (400.0, 1.0))
    assert keyframe_map.map_keyframes(only, K, mapper="incremental")[1:] == ("incremental", 1, None)


def test_a_short_clip_gets_enough_keyframes_for_the_focal_search():
    from tram_engine.camera import keyframe_map

    assert keyframe_map.densify_keyframes([0, 12, 18, 22, 34, 46, 47], 16) == [
        0, 3, 6, 9, 12, 15, 18, 22, 25, 28, 31, 34, 37, 40, 46, 47]
    assert keyframe_map.densify_keyframes([0, 1, 2], 16) == [0, 1, 2]           # no frame in between to add
    assert keyframe_map.densify_keyframes(list(range(0, 200, 10)), 16) == list(range(0, 200, 10))
