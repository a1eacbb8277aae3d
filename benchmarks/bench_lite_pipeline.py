"""Throughput of the lite stages on this machine, each against a baseline measured in the same run.

  .venv/bin/python benchmarks/bench_lite_pipeline.py [--frames 150]
people+body: BlazePose in video (tracking) mode + skeleton fit, vs BlazePose re-detecting every frame.
camera: keyframe SfM + tracked PnP (ours) vs COLMAP mapping every frame, on the 7-Scenes subset.
Goals (issues 5 and 6): camera >= 2 video frames/s end to end, people + body >= 5 frames/s at 640x360.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import cv2

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"


def people_body(frames, static_image_mode: bool):
    from tram_engine.body.lite import fit_body
    from tram_engine.people.bundle import import_mediapipe
    from tram_engine.people.lite import detect_people

    H, W = frames[0].shape[:2]
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        if static_image_mode:
            pose = import_mediapipe().solutions.pose.Pose(static_image_mode=True, model_complexity=1,
                                                          enable_segmentation=True)
            for img in frames:
                pose.process(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
            pose.close()
            return time.perf_counter() - t0
        people = detect_people(iter(frames), Path(tmp), (W, H))
        for track in people.tracks:
            fit_body(track, (max(W, H), max(W, H), W / 2, H / 2))
        return time.perf_counter() - t0


def camera_ours(frames, K):
    from tram_engine.camera import estimate_camera

    t0 = time.perf_counter()
    estimate_camera(frames, intrinsics=K)
    return time.perf_counter() - t0


def camera_every_frame(frames, K):
    import pycolmap

    work = Path(tempfile.mkdtemp())
    try:
        (work / "images").mkdir()
        for i, img in enumerate(frames):
            cv2.imwrite(str(work / "images" / f"{i:06d}.jpg"), img)
        t0 = time.perf_counter()
        reader = pycolmap.ImageReaderOptions()
        reader.camera_model = "PINHOLE"
        reader.camera_params = ",".join(str(v) for v in K)
        ext = pycolmap.FeatureExtractionOptions()
        ext.num_threads, ext.use_gpu = 2, False
        pycolmap.extract_features(work / "db.db", work / "images", camera_mode=pycolmap.CameraMode.SINGLE,
                                  reader_options=reader, extraction_options=ext, device=pycolmap.Device.cpu)
        m = pycolmap.FeatureMatchingOptions()
        m.num_threads, m.use_gpu = 2, False
        p = pycolmap.SequentialPairingOptions()
        p.overlap, p.loop_detection = 8, False
        pycolmap.match_sequential(work / "db.db", matching_options=m, pairing_options=p, device=pycolmap.Device.cpu)
        o = pycolmap.IncrementalPipelineOptions()
        o.num_threads = 2
        o.ba_refine_focal_length = o.ba_refine_principal_point = o.ba_refine_extra_params = False
        (work / "sparse").mkdir()
        pycolmap.incremental_mapping(work / "db.db", work / "images", work / "sparse", options=o)
        return time.perf_counter() - t0
    finally:
        shutil.rmtree(work, ignore_errors=True)


def main() -> int:
    import pycolmap

    pycolmap.logging.minloglevel = 2
    p = argparse.ArgumentParser()
    p.add_argument("--frames", type=int, default=150)
    args = p.parse_args()
    rows = []
    tennis = DATA / "videos_people" / "gvhmr_tennis.mp4"
    if tennis.is_file():
        cap = cv2.VideoCapture(str(tennis))
        frames = []
        while len(frames) < args.frames:
            ok, img = cap.read()
            if not ok:
                break
            frames.append(cv2.resize(img, (640, 360)))
        n = len(frames)
        ours = people_body(frames, static_image_mode=False)
        base = people_body(frames, static_image_mode=True)
        rows.append(("people+body: BlazePose tracking + fit (ours)", n, ours))
        rows.append(("people: BlazePose detect every frame (baseline)", n, base))
    scenes = DATA / "sevenscenes_rgbd_subset" / "frames"
    if scenes.is_dir():
        n = min(args.frames, 150)
        frames = [cv2.imread(str(scenes / f"frame-{i:06d}.color.jpg")) for i in range(n)]
        K = (585.0, 585.0, 320.0, 240.0)
        rows.append(("camera: keyframe SfM + tracked PnP (ours), 640x480", n, camera_ours(frames, K)))
        rows.append(("camera: COLMAP on every frame (baseline), 640x480", n, camera_every_frame(frames, K)))
    if not rows:
        print("no benchmark data in ../shared/data")
        return 1
    print(f"{'step':<56}{'frames':>7}{'seconds':>9}{'frames/s':>10}")
    for name, n, sec in rows:
        print(f"{name:<56}{n:>7}{sec:>9.2f}{n / sec:>10.1f}")
    for i in range(0, len(rows), 2):
        ours, base = rows[i], rows[i + 1]
        print(f"speed-up {ours[0].split(':')[0]}: {base[2] / ours[2]:.1f}x over the baseline")
    return 0


if __name__ == "__main__":
    sys.exit(main())
