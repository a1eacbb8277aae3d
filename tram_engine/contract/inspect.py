"""`tram inspect`: a short human- or machine-readable summary of a result file."""

from __future__ import annotations

import numpy as np

from .schema import Result


def summarize(result: Result) -> dict:
    s, c = result.source, result.camera
    stats = result.extra.get("camera_stats", {}) if isinstance(result.extra, dict) else {}
    path_length = float(np.linalg.norm(np.diff(c.t, axis=0), axis=1).sum()) if len(c.t) > 1 else 0.0
    people = []
    for p in result.people:
        frames = np.asarray(p.frames)
        people.append({
            "id": p.track_id,
            "name": p.name,
            "body_model": p.body_model,
            "detected_frames": int(frames.size),
            "frame_range": [int(frames[0]), int(frames[-1])] if frames.size else None,
            "coverage": float(frames.size / s.num_frames) if s.num_frames else 0.0,
            "mean_confidence": float(np.mean(p.confidence)) if frames.size else 0.0,
            "root_path_m": float(np.linalg.norm(np.diff(p.joints_world[:, 0], axis=0), axis=1).sum())
            if frames.size > 1 else 0.0,
        })
    return {
        "take": result.take,
        "video": s.video,
        "frames": s.num_frames,
        "frame_range": list(s.frame_range),
        "video_frames": s.frame_count,
        "fps": s.fps,
        "capture_fps": s.capture_fps,
        "size": [s.width, s.height],
        "focal_px": [float(c.intrinsics[0]), float(c.intrinsics[1])],
        "principal_point_px": [float(c.intrinsics[2]), float(c.intrinsics[3])],
        "focal_source": c.focal_source,
        "focal_consistent_px": stats.get("focal_consistent_px"),
        "focal_consistent_open": stats.get("focal_consistent_open"),
        "zoom": None if c.focal_scale is None else [float(np.min(c.focal_scale)), float(np.max(c.focal_scale))],
        "lens": result.extra.get("lens") if isinstance(result.extra, dict) else None,
        "camera_static": c.static,
        "camera_valid_frames": int(np.count_nonzero(c.valid)),
        "camera_path_m": path_length,
        "scale": c.scale,
        "scale_source": c.scale_source,
        "backends": result.backends,
        "engine_version": result.engine_version,
        "people": people,
        "warnings": result.warnings,
    }


def _consistent(summary: dict) -> str:
    """The focals the camera's map fits within 5%, where the camera stage measured them."""
    span, open_ends = summary.get("focal_consistent_px"), summary.get("focal_consistent_open") or (False, False)
    if not span:
        return ""
    return (f"; the footage fits {'<=' if open_ends[0] else ''}{span[0]:.0f} to "
            f"{'>=' if open_ends[1] else ''}{span[1]:.0f} px")


def _lens_line(summary: dict) -> list[str]:
    lens = summary.get("lens") or {}
    if lens.get("model") != "fisheye-equidistant":
        return []
    copy = f"; undistorted frames in {lens['undistorted_video']}" if lens.get("undistorted_video") else ""
    return [f"lens      fisheye (equidistant), {lens['focal_px']:.1f} px ({lens.get('focal_source', '?')}){copy}"]


def format_summary(summary: dict) -> str:
    lines = [
        f"take      {summary['take'] or '-'}",
        f"video     {summary['video']}  ({summary['size'][0]}x{summary['size'][1]}, {summary['fps']:.3f} fps"
        + (f", filmed at {summary['capture_fps']:g}" if summary.get("capture_fps") else "") + ")",
        f"frames    {summary['frames']} processed: {summary['frame_range'][0]}..{summary['frame_range'][1] - 1}"
        f" of {summary['video_frames']}",
        f"focal     fx {summary['focal_px'][0]:.1f} px, fy {summary['focal_px'][1]:.1f} px ({summary['focal_source']})"
        + _consistent(summary)
        + (f"; zooms {summary['zoom'][0]:.2f}-{summary['zoom'][1]:.2f}x of that" if summary.get("zoom") else ""),
        *_lens_line(summary),
        f"camera    {'static' if summary['camera_static'] else 'moving'}, path {summary['camera_path_m']:.2f} m, "
        f"{summary['camera_valid_frames']}/{summary['frames']} frames with a pose",
        f"scale     {summary['scale']:.4f} ({summary['scale_source']})",
        "backends  " + (", ".join(f"{k}={v}" for k, v in summary["backends"].items()) or "-"),
        f"people    {len(summary['people'])}",
    ]
    for p in summary["people"]:
        rng = f"{p['frame_range'][0]}..{p['frame_range'][1]}" if p["frame_range"] else "-"
        lines.append(f"  #{p['id']:<4} {p['detected_frames']} frames ({100 * p['coverage']:.0f}%), range {rng}, "
                     f"{p['body_model']}, confidence {p['mean_confidence']:.2f}, root path {p['root_path_m']:.2f} m")
    lines.append(f"warnings  {len(summary['warnings'])}")
    lines.extend(f"  - {w}" for w in summary["warnings"])
    return "\n".join(lines)
