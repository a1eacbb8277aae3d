"""A controllable child for tram batch's scheduler tests, in place of `tram reconstruct`:

  python -m tram_engine.batch DRIVER_PID helpers.batch_child MODE RESULT [PID_FILE]

ok: writes a synthetic result file (seeded) to RESULT; fail: a protocol error event, exit 2;
no-person: exit 3; crash: kills itself (SIGKILL); wait: writes its pid to PID_FILE, then waits
for a signal (SIGINT ends it with 130, as tram reconstruct does); stubborn: the same, ignoring SIGINT.
"""

import json
import os
import signal
import sys


def emit(**message):
    print(json.dumps(message), flush=True)


def main(argv):
    mode, result = argv[0], argv[1]
    emit(event="start", job="reconstruct", protocol=1)
    emit(event="progress", stage="people", done=0, total=5, message=mode)
    if mode == "ok":
        import numpy as np
        from helpers.synthetic import random_result

        from tram_engine.contract import save_result

        save_result(random_result(np.random.default_rng(7), num_frames=20, num_people=1, start=0), result)
        emit(event="done", result=result)
        return 0
    if mode == "fail":
        emit(event="error", message=f"{result}: stand-in failure")
        print("tram reconstruct: error: stand-in failure", file=sys.stderr)
        return 2
    if mode == "no-person":
        emit(event="error", message="no person found in frames 0..4")
        return 3
    if mode == "crash":
        os.kill(os.getpid(), signal.SIGKILL)
    if mode in ("wait", "stubborn"):
        if mode == "stubborn":
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        with open(argv[2], "w") as fh:
            fh.write(str(os.getpid()))
        try:
            while True:
                signal.pause()
        except KeyboardInterrupt:
            return 130
    raise SystemExit(f"unknown mode {mode!r}")


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
