#!/usr/bin/env bash
# The suite on a fresh clone, N times in a row, optionally with every core kept busy by another
# process: a test that passes only on a quiet or a warm machine fails here.
#
#   bash scripts/stress_suite.sh [--runs N] [--load] [--fresh-each] [--keep]
#
# --runs N      run .ci/run N times (default 3); the first run on a clone also sets up its .venv
#               and renders the test scenes, later runs reuse them
# --load        one busy loop per core for the whole stress, started and stopped here
# --fresh-each  a new clone for every run (each run then sets up and renders from nothing)
# --keep        keep the temporary clone(s) and logs
# --overlay F   copy the working tree's F (relative to the repo) into each clone: an uncommitted
#               edit to test with the committed rest (repeatable)
# --patch P     git apply the patch file P in each clone (repeatable)
# The clone is of the committed HEAD (uncommitted edits are not tested). ../shared next to the
# repository is linked next to the clone, so tests that need the shared data run there too.
set -euo pipefail

runs=3 load=0 fresh_each=0 keep=0
overlays=() patches=()
while [ $# -gt 0 ]; do
    case "$1" in
        --runs) runs="$2"; shift 2 ;;
        --load) load=1; shift ;;
        --fresh-each) fresh_each=1; shift ;;
        --keep) keep=1; shift ;;
        --overlay) overlays+=("$2"); shift 2 ;;
        --patch) patches+=("$(cd "$(dirname "$2")" && pwd)/$(basename "$2")"); shift 2 ;;
        *) echo "stress_suite: unknown option $1" >&2; exit 2 ;;
    esac
done

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
work="$(mktemp -d "${TMPDIR:-/tmp}/tram-stress-XXXXXX")"
busy_pids=()
run_pid=""

cleanup() {
    if [ -n "$run_pid" ]; then
        kill -TERM -- "-$run_pid" 2>/dev/null || true     # the run's own process group: pytest, renders
    fi
    for pid in "${busy_pids[@]}"; do
        kill "$pid" 2>/dev/null || true
    done
    if [ "$keep" = 1 ]; then
        echo "stress_suite: kept $work"
    else
        rm -rf "$work"
    fi
}
trap cleanup EXIT
trap 'echo "stress_suite: stopped" >&2; exit 130' INT TERM

clone() {
    local dest="$work/$1"
    mkdir -p "$dest"
    git clone --quiet "$repo" "$dest/repo"
    for f in "${overlays[@]}"; do
        cp "$repo/$f" "$dest/repo/$f"
    done
    for p in "${patches[@]}"; do
        git -C "$dest/repo" apply "$p"
    done
    if [ -d "$repo/../shared" ]; then
        ln -s "$(cd "$repo/../shared" && pwd)" "$dest/shared"
    fi
    echo "$dest/repo"
}

if [ "$load" = 1 ]; then
    for _ in $(seq "$(nproc)"); do
        ( while :; do :; done ) &
        busy_pids+=("$!")
    done
    echo "stress_suite: $(nproc) busy loops running (pids ${busy_pids[*]})"
fi

echo "stress_suite: $runs run(s) of .ci/run, commit $(git -C "$repo" rev-parse --short HEAD)$(printf "%s" "${overlays[*]:+ with ${overlays[*]} from the working tree}${patches[*]:+ patched by ${patches[*]}}"), load=$load"
clone_dir="$(clone clone0)"
results=()
failed=0
for i in $(seq "$runs"); do
    if [ "$fresh_each" = 1 ] && [ "$i" -gt 1 ]; then
        clone_dir="$(clone "clone$i")"
    fi
    log="$work/run$i.log"
    start=$(date +%s)
    # In its own process group and waited for, so that a stop ends it at once (see cleanup).
    setsid bash "$clone_dir/.ci/run" >"$log" 2>&1 &
    run_pid=$!
    if wait "$run_pid"; then status=pass; else status=FAIL; failed=1; fi
    run_pid=""
    seconds=$(( $(date +%s) - start ))
    summary="$(grep -E '^(=+ )?[0-9]+ (passed|failed)|[0-9]+ (passed|failed|error)' "$log" | tail -1 || true)"
    results+=("run $i: $status in ${seconds} s  ${summary}")
    echo "${results[-1]}"
    if [ "$status" = FAIL ]; then
        grep -E '^(FAILED|ERROR) ' "$log" | head -20 || tail -20 "$log"
        cp "$log" "${TMPDIR:-/tmp}/tram-stress-run$i.log"
        echo "stress_suite: full log of run $i in ${TMPDIR:-/tmp}/tram-stress-run$i.log"
    fi
done
echo "stress_suite: summary (load=$load)"
printf '  %s\n' "${results[@]}"
exit "$failed"
