"""Run the engine as a child process and read its JSON progress lines without blocking.

No bpy (only the engine's stdlib-only progress protocol), so the same runner serves the modal
operator (polled from a timer), the synchronous background path and tests. The child gets its
own process group, so cancelling ends it and anything it started.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field

from ._engine import progress

_parse = progress.parse_line


@dataclass
class JobState:
    stage: str = ""
    done: int = 0
    total: int = 0
    message: str = ""
    warnings: list = field(default_factory=list)
    log: deque = field(default_factory=lambda: deque(maxlen=200))
    result: str = ""
    error: str = ""

    @property
    def fraction(self) -> float:
        return min(1.0, self.done / self.total) if self.total else 0.0

    @property
    def status_text(self) -> str:
        if self.error:
            return f"TRAM failed: {self.error}"
        if not self.stage:
            return "TRAM: starting engine..."
        pct = f" {100 * self.fraction:.0f}%" if self.total else ""
        return f"TRAM {self.stage}{pct} {self.message}".rstrip()


class EngineJob:
    def __init__(self, command: list[str], cwd: str | None = None, env: dict | None = None):
        self.command = [str(c) for c in command]
        self.cwd = cwd
        self.env = env
        self.state = JobState()
        self.process: subprocess.Popen | None = None
        self.returncode: int | None = None
        self.cancelled = False
        self._lines: deque = deque()
        self._reader: threading.Thread | None = None
        self._stderr_tail: deque = deque(maxlen=40)

    def start(self) -> None:
        kwargs = {}
        if os.name == "nt":
            kwargs["creationflags"] = subprocess.CREATE_NEW_PROCESS_GROUP
        else:
            kwargs["start_new_session"] = True
        env = dict(os.environ if self.env is None else self.env)
        env.setdefault("PYTHONUNBUFFERED", "1")
        try:
            self.process = subprocess.Popen(
                self.command, cwd=self.cwd, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                stderr=subprocess.PIPE, text=True, encoding="utf-8", errors="replace", bufsize=1, **kwargs)
        except OSError as exc:
            self.state.error = f"cannot start the engine ({self.command[0]}): {exc}"
            self.returncode = -1
            return
        # Reader threads only move text from the pipes into deques; they never touch bpy.
        self._reader = threading.Thread(target=self._pump, args=(self.process.stdout, self._lines), daemon=True)
        self._reader.start()
        self._err_reader = threading.Thread(target=self._pump, args=(self.process.stderr, self._stderr_tail),
                                            daemon=True)
        self._err_reader.start()

    @staticmethod
    def _pump(stream, sink: deque) -> None:
        for line in stream:
            sink.append(line)
        stream.close()

    def poll(self) -> bool:
        """Apply whatever the child printed; True while it still runs."""
        while self._lines:
            self._apply(_parse(self._lines.popleft()))
        if self.process is None or self.returncode is not None:
            return False
        code = self.process.poll()
        if code is None:
            return True
        self._reader.join(timeout=5)
        self._err_reader.join(timeout=5)
        while self._lines:
            self._apply(_parse(self._lines.popleft()))
        self.returncode = code
        if code != 0 and not self.state.error and not self.cancelled:
            tail = "".join(self._stderr_tail).strip().splitlines()
            self.state.error = tail[-1] if tail else f"engine exited with code {code}"
        return False

    def _apply(self, message: dict) -> None:
        event = message.get("event")
        s = self.state
        if event == "progress":
            s.stage = str(message.get("stage", s.stage))
            s.done = int(message.get("done", 0))
            s.total = int(message.get("total", 0))
            s.message = str(message.get("message", ""))
        elif event == "warning":
            s.warnings.append(str(message.get("message", "")))
        elif event == "done":
            s.result = str(message.get("result", ""))
        elif event == "error":
            s.error = str(message.get("message", "engine error"))
        elif message.get("message"):
            s.log.append(message["message"])

    def wait(self, on_update=None, interval: float = 0.1) -> int:
        """Run to the end (background mode); on_update(state) after each poll."""
        while self.poll():
            if on_update:
                on_update(self.state)
            time.sleep(interval)
        if on_update:
            on_update(self.state)
        return self.returncode

    def cancel(self, grace: float = 3.0) -> None:
        """Interrupt the child (SIGINT / CTRL_BREAK), then kill it if it does not stop in time."""
        self.cancelled = True
        proc = self.process
        if proc is None or proc.poll() is not None:
            self.poll()
            return
        try:
            if os.name == "nt":
                proc.send_signal(signal.CTRL_BREAK_EVENT)
            else:
                os.killpg(proc.pid, signal.SIGINT)
            proc.wait(timeout=grace)
        except (subprocess.TimeoutExpired, ProcessLookupError, OSError):
            try:
                if os.name == "nt":
                    proc.kill()
                else:
                    os.killpg(proc.pid, signal.SIGKILL)
            except (ProcessLookupError, OSError):
                pass
            proc.wait(timeout=grace)
        self.poll()


def engine_command(python: str, *args: str) -> list[str]:
    """The command line for `python -m tram_engine ARGS`."""
    return [python or sys.executable, "-m", "tram_engine", *args]
