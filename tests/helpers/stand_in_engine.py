"""A stand-in for `python -m tram_engine reconstruct ...` that tests the add-on's process handling.

It is not the engine: it speaks the same JSON progress protocol and copies a prepared result
file. TRAM_STAND_IN_MODE: ok (default), slow (runs until interrupted), fail.
"""

import json
import os
import shutil
import signal
import sys
import time


def emit(**message):
    print(json.dumps(message), flush=True)


def main(argv):
    args = argv[argv.index("reconstruct") + 1:] if "reconstruct" in argv else argv
    output = args[args.index("-o") + 1]
    mode = os.environ.get("TRAM_STAND_IN_MODE", "ok")
    pid_file = os.environ.get("TRAM_STAND_IN_PID")
    if pid_file:
        with open(pid_file, "w") as fh:
            fh.write(str(os.getpid()))
    with open(os.environ.get("TRAM_STAND_IN_ARGS", os.devnull), "w") as fh:
        json.dump(argv, fh)
    emit(event="start", job="reconstruct", protocol=1)
    if mode == "fail":
        emit(event="error", message="no person found in /videos/empty.mp4")
        return 3
    if mode == "slow":
        signal.signal(signal.SIGINT, lambda *a: sys.exit(130))
        i = 0
        while True:
            emit(event="progress", stage="people", done=i, total=10 ** 6, message="")
            i += 1
            time.sleep(0.02)
    for i in range(5):
        emit(event="progress", stage="camera", done=i + 1, total=5, message=f"frame {i}")
    emit(event="warning", message="stand-in warning")
    os.makedirs(os.path.dirname(output) or ".", exist_ok=True)
    shutil.copyfile(os.environ["TRAM_STAND_IN_RESULT"], output)
    emit(event="done", result=output)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
