"""`tram batch`: many clips, each through `tram reconstruct` in a child process, resumable.

Every clip's outputs go to `OUT/<clip>/<clip>.npz` (and `.blend` / `.fbx`, its stage cache
`<clip>.tram-cache/` and its log `<clip>.log`). `OUT/tram-batch.json` (the manifest) records each
clip's state: pending, running, done or failed (with its error). Only this driver writes it, always
whole (a temp file renamed over it), so a crash or a kill leaves the last state it wrote.

A clip runs as child processes (the engine, then the Blender conversion when asked), so a crash or
a kill of one clip cannot hurt the driver or the others. Locally the driver keeps `jobs` children
running; with Ray each clip is one Ray task that runs the same children on a worker node (OUT must
be a path every node sees). A child dies with its parent (Linux: PR_SET_PDEATHSIG), so a killed
driver leaves no clip running behind it.

Re-running the same command resumes: done clips are skipped, clips left running by a killed driver
and clips stopped by Ctrl-C are pending again, failed clips are retried (unless `no_retry`); each
clip's stage cache lets a half-done clip go on from its last finished stage.

Clip names: a clip keeps the name the manifest gave it before. A new clip is named after its file
stem (a frame folder: its folder name); when several clips share a stem (or the name is taken),
each is named `<stem>-<parent folder>`, and `<stem>-<8 hex of its path's SHA-1>` when that is
still not unique.
"""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from .batch_manifest import Clip, Manifest, expand_inputs, new_entry

EXIT_NO_PERSON = 3
INTERRUPTED = 130
STOP_GRACE_S = 20.0          # a stopped child gets this long to end itself before it is killed
LITE_JOB_MEMORY_GB = 2.0     # peak memory of one lite clip, a few hundred frames of 720p
PAPER_JOB_MEMORY_GB = 8.0


# ---------------------------------------------------------------- one clip

@dataclass
class BatchOptions:
    out: Path
    reconstruct_args: list = field(default_factory=list)   # forwarded to every `tram reconstruct`
    blend: bool = False
    fbx: bool = False
    no_retry: bool = False
    jobs: int | None = None
    ray: str | None = None       # None: local processes; "local", "auto" or an address: Ray
    gpu: bool = False            # a paper stage that may run on a GPU: one GPU per clip
    device: str = "auto"         # the forwarded --device: "cuda" insists on a GPU


def clip_paths(out: Path, name: str) -> dict:
    folder = out / name
    return {"folder": folder, "result": folder / f"{name}.npz", "cache": folder / f"{name}.tram-cache",
            "blend": folder / f"{name}.blend", "fbx": folder / f"{name}.fbx", "log": folder / f"{name}.log"}


def clip_steps(clip: Clip, options: BatchOptions) -> list[tuple[str, list[str]]]:
    """(step, argv after `python -m tram_engine.batch`) for each child process the clip needs."""
    paths = clip_paths(options.out, clip.name)
    steps = [("reconstruct", ["tram_engine", "reconstruct", str(clip.input), "-o", str(paths["result"]),
                              "--progress", "json", *options.reconstruct_args])]
    if options.blend or options.fbx:
        blend = ["tram_blender.batch", str(paths["result"]), "--out", str(_partial(paths["blend"]))]
        if options.fbx:
            blend += ["--fbx", str(_partial(paths["fbx"]))]
        steps.append(("blend", blend))
    return steps


def _partial(path: Path) -> Path:
    return path.with_name(f".{path.stem}.partial{path.suffix}")


def _child_command(argv: list[str]) -> list[str]:
    return [sys.executable, "-m", "tram_engine.batch", str(os.getpid()), *argv]


def _child_env(gpu_index: int | None = None) -> dict:
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[1])
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env["PYTHONUNBUFFERED"] = "1"
    if gpu_index is not None:
        env["CUDA_VISIBLE_DEVICES"] = str(gpu_index)
    return env


class ClipRun:
    """One clip's child processes, one after another; fed the children's JSON lines."""

    def __init__(self, clip: Clip, options: BatchOptions, gpu_index: int | None = None):
        self.clip = clip
        self.options = options
        self.paths = clip_paths(options.out, clip.name)
        self.steps = clip_steps(clip, options)
        self.gpu_index = gpu_index
        self.step = -1
        self.process: subprocess.Popen | None = None
        self.stage = ""                # the engine's current stage, for the display
        self.done_frames = (0, 0)
        self.error = ""
        self.warnings: list = []
        self.started = time.perf_counter()

    def start_next(self, lines: queue.Queue | None) -> bool:
        """Starts the next step's child; False when there is none. Its stdout lines go to `lines`
        (read by a thread) or, when None, are read by the caller (blocking)."""
        self.step += 1
        if self.step >= len(self.steps):
            return False
        name, argv = self.steps[self.step]
        self.stage = name
        self.paths["folder"].mkdir(parents=True, exist_ok=True)
        with open(self.paths["log"], "a", encoding="utf-8") as log:
            log.write(f"--- {time.strftime('%Y-%m-%d %H:%M:%S')} {name}: {' '.join(argv)}\n")
        log = open(self.paths["log"], "a", encoding="utf-8")
        try:
            # Its own session: a terminal's Ctrl-C reaches the driver only, which stops the children itself.
            self.process = subprocess.Popen(_child_command(argv), stdout=subprocess.PIPE, stderr=log,
                                            stdin=subprocess.DEVNULL, text=True, bufsize=1,
                                            env=_child_env(self.gpu_index), cwd=str(self.paths["folder"]),
                                            start_new_session=True)
        finally:
            log.close()
        if lines is not None:
            threading.Thread(target=_pump, args=(self, self.process, lines), daemon=True).start()
        return True

    def handle(self, line: str) -> None:
        from .progress import parse_line

        message = parse_line(line)
        event = message.get("event")
        if event == "progress":
            self.stage = str(message.get("stage", ""))
            self.done_frames = (int(message.get("done", 0)), int(message.get("total", 0)))
        elif event == "error":
            self.error = str(message.get("message", ""))
        elif event == "warning":
            self.warnings.append(str(message.get("message", "")))
        elif event == "log" and line.startswith("FAIL"):      # tram_blender.batch's line for a failed input
            self.error = line.strip()

    def step_failed(self, code: int) -> str:
        """The error of a step that ended with `code` (not 0), for the manifest."""
        name = self.steps[self.step][0]
        if code == EXIT_NO_PERSON and name == "reconstruct":
            return f"no person: {self.error or 'no person found'}"
        if code < 0:
            return f"{name}: killed by signal {signal.Signals(-code).name}"
        detail = self.error or _last_line(self.paths["log"]) or "no message"
        return f"{name}: exit code {code}: {detail}"

    def finish_outputs(self) -> None:
        """The Blender step wrote partial files: they become the clip's outputs only now."""
        if not (self.options.blend or self.options.fbx):
            return
        blend = _partial(self.paths["blend"])
        if self.options.blend:
            os.replace(blend, self.paths["blend"])
        else:
            blend.unlink(missing_ok=True)
        if self.options.fbx:
            os.replace(_partial(self.paths["fbx"]), self.paths["fbx"])


def _pump(run: ClipRun, process: subprocess.Popen, lines: queue.Queue) -> None:
    for line in process.stdout:
        lines.put((run, process, line))
    process.stdout.close()
    lines.put((run, process, None))       # end of this child's output


def _last_line(log: Path) -> str:
    try:
        text = log.read_text(encoding="utf-8", errors="replace").strip().splitlines()
    except OSError:
        return ""
    for line in reversed(text):
        if line.strip() and not line.startswith("---") and not line.startswith("warning:"):
            return line.strip()[-400:]
    return ""


def run_clip_blocking(clip: Clip, options: BatchOptions) -> dict:
    """All of a clip's steps in this process's children, waiting for each (a Ray task's body)."""
    run = ClipRun(clip, options)
    while run.start_next(None):
        for line in run.process.stdout:
            run.handle(line)
        code = run.process.wait()
        if code != 0:
            return {"ok": False, "error": run.step_failed(code), "seconds": time.perf_counter() - run.started}
    run.finish_outputs()
    return {"ok": True, "error": "", "seconds": time.perf_counter() - run.started}


# ---------------------------------------------------------------- results

def summarize_clip(out: Path, name: str) -> dict:
    """frames, people, warnings and the real-footage verdict of a finished clip's result file."""
    from .bench_real import people_keypoints
    from .contract import load_result
    from .metrics.plausibility import evaluate

    paths = clip_paths(out, name)
    result = load_result(paths["result"])
    _, verdict = evaluate(result, people_keypoints(paths["cache"]))
    return {"frames": int(result.source.num_frames), "people": len(result.people),
            "warnings": list(result.warnings), "verdict": verdict.summary(), "plausible": verdict.ok}


def _outputs_present(out: Path, name: str, options: BatchOptions) -> bool:
    paths = clip_paths(out, name)
    wanted = ["result"] + (["blend"] if options.blend else []) + (["fbx"] if options.fbx else [])
    return all(paths[k].is_file() for k in wanted)


def plan(clips: list[Clip], manifest: Manifest, options: BatchOptions) -> list[Clip]:
    """Brings the manifest up to date with this run's clips and options; returns the clips to run."""
    same_options = manifest.data.get("options") in (None, options.reconstruct_args)
    manifest.data["options"] = options.reconstruct_args
    todo = []
    for clip in clips:
        entry = manifest.clips.setdefault(clip.name, new_entry(clip))
        if entry["state"] == "running":                 # its driver was killed: the clip never finished
            entry.update(state="pending", error="")
        if entry["state"] == "done" and not (same_options and _outputs_present(options.out, clip.name, options)):
            entry.update(state="pending", error="")     # other options or a missing output: redo (cached stages stay)
        if entry["state"] == "failed" and not options.no_retry:
            entry.update(state="pending")
        if entry["state"] == "pending":
            todo.append(clip)
    manifest.save()
    return todo


def default_jobs(gpu: bool) -> tuple[int, int]:
    """(jobs, GPUs) this machine allows: a clip per GPU with a GPU backend (1 without a GPU), else
    half the cores (the lite pipeline keeps about two busy), at most what the free memory holds."""
    cores = os.cpu_count() or 1
    gpus = _gpu_count() if gpu else 0
    per_job = PAPER_JOB_MEMORY_GB if gpu else LITE_JOB_MEMORY_GB
    by_memory = max(1, int(_available_memory_gb() // per_job))
    jobs = max(gpus, 1) if gpu else max(1, cores // 2)
    return max(1, min(jobs, by_memory)), gpus


def _gpu_count() -> int:
    try:
        import torch
    except ImportError:
        return 0
    return torch.cuda.device_count() if torch.cuda.is_available() else 0


def _available_memory_gb() -> float:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) / 2**20
    except OSError:
        pass
    return 64.0         # unknown: the cores decide


# ---------------------------------------------------------------- display

def _log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


class Display:
    """An overall bar and a line per worker on a terminal; one log line per finished clip otherwise."""

    def __init__(self, total: int, done: int, workers: int, log=None):
        self.log = log or _log
        self.bar = None
        self.lines = []
        if sys.stderr.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=done, desc="clips", unit="clip", position=0, file=sys.stderr)
            self.lines = [tqdm(total=0, bar_format="{desc}", position=k + 1, file=sys.stderr)
                          for k in range(workers)]

    def worker(self, slot: int, run: ClipRun | None) -> None:
        if slot < len(self.lines):
            done, total = run.done_frames if run else (0, 0)
            text = "idle" if run is None else f"{run.clip.name}: {run.stage}" + (f" {done}/{total}" if total else "")
            self.lines[slot].set_description_str(f"  [{slot + 1}] {text}")

    def finished(self, name: str, entry: dict) -> None:
        text = f"{name}: {entry['state']}" + (f" ({entry['error']})" if entry.get("error") else "") + \
            (f" in {entry['seconds']:.0f} s" if entry.get("seconds") else "")
        if self.bar is not None:
            self.bar.update(1)
            self.bar.write(text, file=sys.stderr)
        else:
            self.log(f"[batch] {text}")

    def close(self) -> None:
        for line in self.lines:
            line.close()
        if self.bar is not None:
            self.bar.close()


# ---------------------------------------------------------------- driver

class BatchInterrupted(Exception):
    pass


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def run_batch(inputs, options: BatchOptions, log=None) -> tuple[list[dict], int]:
    """Runs the clips (resuming OUT's manifest); returns (summary rows of this run's clips, exit code):
    0 all done, 1 any failed, 130 stopped (Ctrl-C / SIGTERM; the stopped clips are pending again)."""
    out = options.out.resolve()
    options.out = out
    out.mkdir(parents=True, exist_ok=True)
    lock = _lock(out)
    try:
        manifest = Manifest.load(out)
        known = {entry["input"]: name for name, entry in manifest.clips.items()}
        clips = expand_inputs(inputs, known)
        todo = plan(clips, manifest, options)
        (log or _log)(f"[batch] {len(clips)} clips in {out}: {len(todo)} to run, "
                      f"{len(clips) - len(todo)} done before (or failed, with no retry)")
        previous = signal.signal(signal.SIGTERM, _raise_interrupt)
        stopped = False
        try:
            if todo:
                runner = _run_ray if options.ray else _run_local
                runner(todo, manifest, options, len(clips) - len(todo), len(clips), log)
        except BatchInterrupted:
            stopped = True
        finally:
            signal.signal(signal.SIGTERM, previous)
        rows = [{"clip": c.name, **manifest.clips[c.name]} for c in clips]
        if stopped:
            return rows, INTERRUPTED
        return rows, 1 if any(r["state"] != "done" for r in rows) else 0
    finally:
        lock.close()


def _lock(out: Path):
    """One driver per OUT: a second one would run the same clips and fight over the manifest."""
    handle = open(out / ".tram-batch.lock", "a+")
    try:
        import fcntl

        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except ImportError:
        pass                        # no flock (Windows): one driver per folder is the user's to keep
    except OSError as exc:
        handle.close()
        raise RuntimeError(f"{out}: another tram batch is running on this folder") from exc
    return handle


def _record(manifest: Manifest, run_clip: Clip, outcome: dict, options: BatchOptions, display: Display) -> None:
    entry = manifest.clips[run_clip.name]
    fields = {"seconds": round(outcome["seconds"], 2), "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    if outcome["ok"]:
        try:
            fields.update(summarize_clip(options.out, run_clip.name), state="done", error="")
        except Exception as exc:    # a result that cannot be read back is this clip's failure, not the batch's
            fields.update(state="failed", error=f"result: {type(exc).__name__}: {exc}")
    else:
        fields.update(state="failed", error=outcome["error"])
    manifest.update(run_clip.name, **fields)
    display.finished(run_clip.name, entry)


def _run_local(todo, manifest, options, done_before, total, log) -> None:
    jobs, gpus = default_jobs(options.gpu)
    jobs = options.jobs or jobs
    (log or _log)(f"[batch] {jobs} at once" + (f" on {gpus} GPUs" if gpus else ""))
    lines: queue.Queue = queue.Queue()
    slots: list[ClipRun | None] = [None] * jobs
    waiting = list(todo)
    display = Display(total, done_before, jobs, log)
    try:
        while waiting or any(slots):
            for k in range(jobs):
                if slots[k] is None and waiting:
                    clip = waiting.pop(0)
                    run = ClipRun(clip, options, gpu_index=(k % gpus) if gpus else None)
                    attempts = manifest.clips[clip.name].get("attempts", 0) + 1
                    manifest.update(clip.name, state="running", error="", attempts=attempts,
                                    started=time.strftime("%Y-%m-%dT%H:%M:%S%z"))
                    run.start_next(lines)
                    slots[k] = run
                    display.worker(k, run)
            try:
                run, process, line = lines.get(timeout=0.5)
            except queue.Empty:
                continue
            if line is not None:
                run.handle(line)
                display.worker(slots.index(run), run)
                continue
            code = process.wait()
            k = slots.index(run)
            if code == 0 and run.start_next(lines):
                continue
            if code == 0:
                run.finish_outputs()
            outcome = {"ok": code == 0, "error": run.step_failed(code) if code else "",
                       "seconds": time.perf_counter() - run.started}
            slots[k] = None
            _record(manifest, run.clip, outcome, options, display)
            display.worker(k, None)
    except KeyboardInterrupt:
        _stop_children([s for s in slots if s is not None], manifest)
        raise BatchInterrupted from None
    finally:
        display.close()


def _stop_children(runs: list[ClipRun], manifest: Manifest) -> None:
    """Ctrl-C: each running child is asked to stop (SIGINT), then killed; its clip is pending again
    (its finished stages stay cached for the next run)."""
    for run in runs:
        if run.process and run.process.poll() is None:
            run.process.send_signal(signal.SIGINT)
    deadline = time.monotonic() + STOP_GRACE_S
    for run in runs:
        if run.process:
            try:
                run.process.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                run.process.kill()
                run.process.wait()
    _requeue_running(manifest)


def _requeue_running(manifest: Manifest) -> None:
    """Stopped clips did not fail: pending again (one stopped while it was being started too)."""
    for entry in manifest.clips.values():
        if entry["state"] == "running":
            entry.update(state="pending", error="")
    manifest.save()


def _ray_clip_task(clip_name: str, clip_input: str, options: BatchOptions) -> dict:
    return run_clip_blocking(Clip(clip_name, Path(clip_input)), options)


def _run_ray(todo, manifest, options, done_before, total, log) -> None:
    try:
        import ray
    except ImportError:
        raise RuntimeError("--ray needs the ray package, which is not installed: pip install 'tram-engine[ray]' "
                           "(or pip install ray), or run without --ray for local processes") from None
    address = None if options.ray == "local" else options.ray
    ray.init(address=address, include_dashboard=False, logging_level="WARNING", log_to_driver=False,
             configure_logging=True)
    signal.signal(signal.SIGTERM, _raise_interrupt)       # ray.init put its own in (it exits at once)
    display = Display(total, done_before, 0, log)
    pending: dict = {}
    try:
        gpus = ray.cluster_resources().get("GPU", 0)
        if options.gpu and gpus < 1 and options.device == "cuda":
            raise RuntimeError(f"Ray cluster {options.ray}: --device cuda asks one GPU per clip, and the "
                               "cluster has none (use --device cpu or auto, or the lite backend)")
        use_gpu = options.gpu and gpus >= 1       # --device auto on a cluster without GPUs: the CPUs
        task = ray.remote(_ray_clip_task).options(num_cpus=1, num_gpus=1 if use_gpu else 0, max_retries=0)
        limit = options.jobs or len(todo)
        waiting = list(todo)
        while waiting or pending:
            while waiting and len(pending) < limit:
                clip = waiting.pop(0)
                attempts = manifest.clips[clip.name].get("attempts", 0) + 1
                manifest.update(clip.name, state="running", error="", attempts=attempts,
                                started=time.strftime("%Y-%m-%dT%H:%M:%S%z"))
                pending[task.remote(clip.name, str(clip.input), options)] = clip
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
            for ref in ready:
                clip = pending.pop(ref)
                try:
                    outcome = ray.get(ref)
                except Exception as exc:     # the task itself died (a node lost, a worker killed)
                    outcome = {"ok": False, "error": f"ray task: {type(exc).__name__}: {exc}", "seconds": 0.0}
                _record(manifest, clip, outcome, options, display)
    except KeyboardInterrupt:
        for ref in pending:
            ray.cancel(ref, force=True)
        _requeue_running(manifest)
        raise BatchInterrupted from None
    finally:
        display.close()
        ray.shutdown()


# ---------------------------------------------------------------- table

def format_rows(rows: list[dict]) -> str:
    header = ["clip", "state", "frames", "s", "people", "warn", "verdict"]
    table = []
    for r in rows:
        failed = r["state"] != "done"
        table.append([r["clip"], r["state"], str(r.get("frames", "-")) if not failed else "-",
                      f"{r['seconds']:.0f}" if r.get("seconds") else "-",
                      str(r.get("people", "-")) if not failed else "-",
                      str(len(r.get("warnings", []))) if not failed else "-",
                      r.get("verdict", "-") if not failed else (r.get("error") or "-")[:120]])
    widths = [max(len(row[i]) for row in [header] + table) for i in range(len(header))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(row, widths)).rstrip() for row in [header] + table]
    done = sum(r["state"] == "done" for r in rows)
    failed = sum(r["state"] == "failed" for r in rows)
    lines.append(f"{done} done, {failed} failed, {len(rows) - done - failed} pending, of {len(rows)}")
    return "\n".join(lines)


def _run_child(argv: list[str]) -> None:
    """`python -m tram_engine.batch PARENT_PID MODULE ARGS...`: MODULE as __main__, dying with the driver."""
    import runpy

    parent, module, args = int(argv[0]), argv[1], argv[2:]
    if sys.platform.startswith("linux"):
        import ctypes

        PR_SET_PDEATHSIG = 1
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() != parent:      # the driver died before the line above
        sys.exit(INTERRUPTED)
    sys.argv = [module, *args]
    runpy.run_module(module, run_name="__main__", alter_sys=True)


if __name__ == "__main__":
    _run_child(sys.argv[1:])
