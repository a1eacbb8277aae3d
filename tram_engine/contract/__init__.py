"""The result file: the contract between the engine (writer) and the Blender extension (reader).

numpy-only, so the extension can import it inside Blender.
"""

from .schema import (
    FORMAT_NAME,
    FORMAT_VERSION,
    ResultFileError,
    Source,
    CameraTrack,
    PersonTrack,
    Result,
)
from .io import save_result, load_result
from .inspect import summarize, format_summary

__all__ = [
    "FORMAT_NAME", "FORMAT_VERSION", "ResultFileError", "Source", "CameraTrack", "PersonTrack",
    "Result", "save_result", "load_result", "summarize", "format_summary",
]
