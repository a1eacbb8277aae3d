"""`tram bench real`: `tram reconstruct` on every clip of a folder, judged by physics and by the picture.

Real clips have no ground truth; each result is measured and checked by
`tram_engine.metrics.plausibility` (human sizes and speeds, feet on the floor, a camera that moves
like a person's, a phone's field of view, the body drawn onto the person in the picture).
"""

from __future__ import annotations

import json
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path


from .metrics.plausibility import Verdict, evaluate, measured_telephoto

VIDEO_SUFFIXES = (".mp4", ".mov", ".avi", ".mkv", ".m4v")
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")


def find_clips(folder: str | Path) -> list[Path]:
    """Videos in folder, and its subfolders that hold frames (sorted by name)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"{folder}: not a folder of clips")
    clips = []
    for path in sorted(folder.iterdir()):
        if path.is_file() and path.suffix.lower() in VIDEO_SUFFIXES:
            clips.append(path)
        elif path.is_dir() and any(p.suffix.lower() in IMAGE_SUFFIXES for p in path.iterdir()):
            clips.append(path)
    return clips


def people_keypoints(cache: Path) -> dict:
    """Track id -> Keypoints2D on SMPL joints, from the people stage's cached landmarks."""
    from .body.lite import smpl_keypoints
    from .people import load_people

    files = sorted(cache.glob("people-*/people.npz"), key=lambda f: f.stat().st_mtime)   # the latest run's
    if not files:
        return {}
    return {int(track.track_id): smpl_keypoints(track) for track in load_people(files[-1]).tracks}


class _StageClock:
    def __init__(self):
        self.spans: dict[str, list[float]] = {}

    def progress(self, stage, done, total, message=""):
        now = time.perf_counter()
        self.spans.setdefault(stage.split(":")[0], [now, now])[1] = now

    def warning(self, message):
        pass


@dataclass
class ClipRun:
    clip: str
    frames: int = 0
    seconds: float = 0.0
    error: str = ""
    numbers: dict = field(default_factory=dict)
    verdict: Verdict | None = None
    stage_seconds: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"clip": self.clip, "frames": self.frames, "seconds": self.seconds, "error": self.error,
                "stage_seconds": self.stage_seconds, "numbers": self.numbers,
                "verdict": self.verdict.to_dict() if self.verdict else None}


def run_clip(clip: Path, work: Path, end: int | None = None, options=None, pictures: Path | None = None) -> ClipRun:
    from .contract import load_result
    from .pipeline import NoPersonError, ReconstructOptions, reconstruct

    options = options or ReconstructOptions()
    if end:
        options.end = end
    out = work / f"{clip.stem}.npz"
    run = ClipRun(clip.name)
    clock = _StageClock()
    t0 = time.perf_counter()
    try:
        reconstruct(clip, out, options, reporter=clock)
    except NoPersonError as exc:
        run.error = f"no person: {exc}"
    except Exception as exc:        # one clip's failure is a row of the table, not the end of the bench
        run.error = f"{type(exc).__name__}: {exc}"
    run.seconds = time.perf_counter() - t0
    run.stage_seconds = {k: b - a for k, (a, b) in clock.spans.items()}
    if run.error:
        return run
    result = load_result(out)
    run.frames = result.source.num_frames
    run.numbers, run.verdict = evaluate(result, people_keypoints(out.parent / f"{out.stem}.tram-cache"))
    if pictures is not None:
        from .pictures import contact_sheet

        pictures.mkdir(parents=True, exist_ok=True)
        contact_sheet(result, pictures / f"{clip.stem}.png")
    return run


def run_bench(folders, end: int | None = None, work: str | None = None, pictures: str | None = None,
              log=print, options_factory=None) -> list[ClipRun]:
    clips = [c for folder in folders for c in find_clips(folder)]
    if not clips:
        raise ValueError(f"no videos or frame folders in {', '.join(map(str, folders))}")
    runs = []
    with tempfile.TemporaryDirectory(prefix="tram-bench-real-") as tmp:
        root = Path(work) if work else Path(tmp)
        for k, clip in enumerate(clips):
            log(f"[bench real] {k + 1}/{len(clips)} {clip.name}")
            folder = root / clip.stem
            folder.mkdir(parents=True, exist_ok=True)
            runs.append(run_clip(clip, folder, end, options_factory() if options_factory else None,
                                 Path(pictures) if pictures else None))
    return runs


# (header, where the value is, format)
CLIP_COLUMNS = [
    ("frames", lambda r, c, p: r.frames, "{}"), ("s", lambda r, c, p: r.seconds, "{:.0f}"),
    ("fps", lambda r, c, p: r.frames / r.seconds if r.seconds else None, "{:.1f}"),
    ("people", lambda r, c, p: len(r.numbers.get("people", [])), "{}"),
    ("person", lambda r, c, p: p.get("name"), "{}"), ("cover", lambda r, c, p: p.get("coverage"), "{:.0%}"),
    ("height_m", lambda r, c, p: p.get("height_m"), "{:.2f}"),
    ("root_v50", lambda r, c, p: p.get("root_speed_median_mps"), "{:.2f}"),
    ("root_v95", lambda r, c, p: p.get("root_speed_p95_mps"), "{:.2f}"),
    ("contact", lambda r, c, p: p.get("contact_share"), "{:.0%}"),
    ("foot_h_m", lambda r, c, p: p.get("contact_foot_height_m"), "{:.2f}"),
    ("steps/min", lambda r, c, p: p.get("cadence_spm"), "{:.0f}"),
    ("step_m", lambda r, c, p: p.get("step_length_m"), "{:.2f}"),
    ("jump_%w", lambda r, c, p: p.get("root_jump_pct_width"), "{:.1f}"),
    ("reproj_px", lambda r, c, p: p.get("reprojection_px"), "{:.1f}"),
    ("reproj_%box", lambda r, c, p: p.get("reprojection_pct_box"), "{:.1f}"),
    ("cam", lambda r, c, p: c.get("motion"), "{}"), ("reg", lambda r, c, p: c.get("registered"), "{:.0%}"),
    ("path_m", lambda r, c, p: c.get("path_m"), "{:.1f}"),
    ("cam_v50", lambda r, c, p: c.get("speed_median_mps"), "{:.2f}"),
    ("cam_v95", lambda r, c, p: c.get("speed_p95_mps"), "{:.2f}"),
    ("fx", lambda r, c, p: c.get("fx"), "{:.0f}"), ("fy", lambda r, c, p: c.get("fy"), "{:.0f}"),
    ("hfov", lambda r, c, p: c.get("hfov_deg"), "{:.0f}"),
    ("fov_long", lambda r, c, p: c.get("fov_long_deg"), "{:.0f}"),
    ("lens", lambda r, c, p: "telephoto" if measured_telephoto(c) else None, "{}"),
    ("cam_h_m", lambda r, c, p: c.get("height_m"), "{:.2f}"),
    ("pitch", lambda r, c, p: c.get("pitch_deg"), "{:.0f}"),
    ("scale", lambda r, c, p: c.get("scale"), "{:.3g}"), ("scale_src", lambda r, c, p: c.get("scale_source"), "{}"),
    ("cue_spread", lambda r, c, p: c.get("scale_spread"), "{:.2f}"),
    ("warn", lambda r, c, p: len(r.numbers.get("warnings", [])), "{}"),
]
CAMERA_ONLY = {"frames", "s", "fps", "people", "cam", "reg", "path_m", "cam_v50", "cam_v95", "fx", "fy", "hfov",
               "fov_long", "lens", "cam_h_m", "pitch", "scale", "scale_src", "cue_spread", "warn"}


def format_table(runs: list[ClipRun]) -> str:
    """One table: a row per clip (its clip-wide numbers and its first person), a row under it for
    every other person; the verdict ends the clip's row. Warnings and errors are listed below."""
    header = ["clip"] + [name for name, _, _ in CLIP_COLUMNS] + ["verdict"]
    rows = []
    for run in runs:
        if run.error:
            rows.append([run.clip] + ["-"] * len(CLIP_COLUMNS) + [f"error ({run.error.split(':')[0]})"])
            continue
        cam = run.numbers["camera"]
        people = run.numbers["people"] or [{}]
        for k, person in enumerate(people):
            cells = [run.clip if k == 0 else "  +"]
            for name, get, fmt in CLIP_COLUMNS:
                if k > 0 and name in CAMERA_ONLY:
                    cells.append("")
                    continue
                value = get(run, cam, person)
                cells.append("-" if value is None else fmt.format(value))
            cells.append(run.verdict.summary() if k == 0 else "")
            rows.append(cells)
    widths = [max(len(r[i]) for r in [header] + rows) for i in range(len(header))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in [header] + rows]
    for run in runs:
        if run.error:
            lines.append(f"{run.clip}: {run.error}")
            continue
        for f in run.verdict.findings:
            lines.append(f"{run.clip}: {f.check} ({f.subject}) {f.value:.3g}, plausible {f.bound}"
                         f"{' [warned]' if f.warned else ' [silent]'}")
        for w in run.numbers.get("warnings", []):
            lines.append(f"{run.clip}: warning: {w}")
    return "\n".join(lines)


def to_json(runs: list[ClipRun]) -> str:
    return json.dumps([r.to_dict() for r in runs], indent=2,
                      default=lambda v: v.item() if hasattr(v, "item") else str(v))
