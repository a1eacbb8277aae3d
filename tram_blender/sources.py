"""The video the user points at: the active movie strip (honouring its trim) or movie clip."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class VideoSource:
    path: str
    name: str
    first_frame: int     # first video frame to process (0-based)
    end_frame: int       # exclusive
    frame_offset: int    # scene frame showing video frame 0
    fps: float


def strip_content_range(frame_start: float, final_start: float, final_end: float, duration: int) -> tuple[int, int]:
    """Video frames [first, end) visible in a strip: content frame i sits at scene frame frame_start + i."""
    first = int(round(final_start - frame_start))
    end = int(round(final_end - frame_start))
    first = max(0, min(first, duration))
    end = max(first, min(end, duration))
    return first, end


def active_video_source(context) -> VideoSource | None:
    import bpy

    seq_scene = getattr(context, "sequencer_scene", None) or context.scene
    editor = seq_scene.sequence_editor if seq_scene else None
    strip = getattr(editor, "active_strip", None) if editor else None
    if strip is not None and strip.type == "MOVIE":
        first, end = strip_content_range(strip.frame_start, strip.frame_final_start, strip.frame_final_end,
                                         strip.frame_duration)
        return VideoSource(bpy.path.abspath(strip.filepath), strip.name, first, end, int(strip.frame_start),
                           float(strip.fps))
    space = getattr(context, "space_data", None)
    clip = getattr(space, "clip", None) or getattr(context.scene, "active_clip", None)
    if clip is not None and clip.source == "MOVIE":
        return VideoSource(bpy.path.abspath(clip.filepath), clip.name, 0, int(clip.frame_duration),
                           int(clip.frame_start), float(clip.fps))
    return None
