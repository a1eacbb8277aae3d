"""Progress reporting: one small callback type for every long job.

The CLI turns it into tqdm bars, `--progress json` into JSON lines on stdout (one object per line,
which the Blender extension reads), and tests into lists.

JSON line protocol (version 1), one object per line, key "event":
  {"event": "start",    "job": str, "protocol": 1}
  {"event": "progress", "stage": str, "done": int, "total": int, "message": str}
  {"event": "warning",  "message": str}
  {"event": "done",     "result": str}            # path of the result file
  {"event": "error",    "message": str}
Lines that are not JSON objects are passed on as log text.
"""

from __future__ import annotations

import json
import sys
from typing import Callable, Protocol

PROTOCOL_VERSION = 1


class Reporter(Protocol):
    def progress(self, stage: str, done: int, total: int, message: str = "") -> None: ...

    def warning(self, message: str) -> None: ...


class NullReporter:
    def progress(self, stage, done, total, message=""):
        pass

    def warning(self, message):
        pass


class JsonLinesReporter:
    """Writes the protocol to a stream (stdout by default), flushing every line."""

    def __init__(self, stream=None, job: str = "tram"):
        self.stream = stream or sys.stdout
        self.emit({"event": "start", "job": job, "protocol": PROTOCOL_VERSION})

    def emit(self, message: dict) -> None:
        self.stream.write(json.dumps(message) + "\n")
        self.stream.flush()

    def progress(self, stage, done, total, message=""):
        self.emit({"event": "progress", "stage": stage, "done": int(done), "total": int(total), "message": message})

    def warning(self, message):
        self.emit({"event": "warning", "message": message})

    def done(self, result: str):
        self.emit({"event": "done", "result": result})

    def error(self, message: str):
        self.emit({"event": "error", "message": message})


class TqdmReporter:
    """One tqdm bar per stage on stderr."""

    def __init__(self):
        self._bars: dict = {}

    def progress(self, stage, done, total, message=""):
        from tqdm import tqdm

        bar = self._bars.get(stage)
        if bar is None:
            bar = self._bars[stage] = tqdm(total=total, desc=stage, unit="frame", leave=True, file=sys.stderr)
        if total != bar.total:
            bar.total = total
        bar.n = done
        if message:
            bar.set_postfix_str(message, refresh=False)
        bar.refresh()
        if done >= total:
            bar.close()

    def warning(self, message):
        print(f"warning: {message}", file=sys.stderr)


def parse_line(line: str) -> dict:
    """A protocol line -> message dict; anything else -> {"event": "log", "message": line}."""
    text = line.strip()
    if text.startswith("{"):
        try:
            message = json.loads(text)
            if isinstance(message, dict) and "event" in message:
                return message
        except json.JSONDecodeError:
            pass
    return {"event": "log", "message": text}


ProgressCallback = Callable[[str, int, int, str], None]
