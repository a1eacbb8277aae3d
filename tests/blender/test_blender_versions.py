"""The Blender tests again under each LTS bpy that scripts/setup.sh installs beside 5.0 (which runs them in
this process): a child pytest in .venv-blender/<series>, judged by its header, its summary line and every
test's outcome in its JUnit report."""

import os
import re
import subprocess
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from conftest import SHARED_DATA

ROOT = Path(__file__).resolve().parents[2]
LTS = {"4.2": "4.2.23", "4.5": "4.5.18"}   # series -> the bpy that scripts/setup.sh pins
# tells tests/blender/conftest.py to end the child as soon as its reports are written
EXIT_AFTER_SESSION = "TRAM_TESTS_EXIT_AFTER_SESSION"
ENGINE_CACHE = "TRAM_TESTS_ENGINE_CACHE"   # the conftest's engine_cache fixture, shared with the child


def outcomes(junit: Path) -> dict[str, tuple[str, str]]:
    """test id -> (passed|failed|error|skipped, message) from a JUnit XML report."""
    found = {}
    for case in ET.parse(junit).getroot().iter("testcase"):
        test_id = f"{case.get('classname')}::{case.get('name')}"
        outcome, message = "passed", ""
        for child in case:
            if child.tag in ("failure", "error", "skipped"):
                outcome = {"failure": "failed"}.get(child.tag, child.tag)
                message = child.get("message") or ""
        found[test_id] = (outcome, message)
    return found


def summary_counts(output: str) -> dict[str, int]:
    """pytest's closing line ('== 80 passed, 2 skipped in 61.2s ==') as {'passed': 80, 'skipped': 2}."""
    lines = [line for line in output.splitlines() if re.search(r"\d+ (passed|failed|error)", line)]
    assert lines, f"no pytest summary line in:\n{output[-3000:]}"
    found = re.findall(r"(\d+) (passed|failed|errors?|skipped|deselected)", lines[-1])
    return {"errors" if word.startswith("error") else word: int(n) for n, word in found}


@pytest.mark.parametrize("series", sorted(LTS))
def test_blender_tests_pass_under_lts(series, tmp_path, engine_cache):
    python = ROOT / ".venv-blender" / series / "bin" / "python"
    if not python.exists():
        pytest.skip(f"Blender {series} LTS not set up: {python} is missing (run scripts/setup.sh)")
    junit = tmp_path / "junit.xml"
    env = dict(os.environ, **{EXIT_AFTER_SESSION: "1", "BLENDER_USER_RESOURCES": str(tmp_path / "blender"),
                              ENGINE_CACHE: str(engine_cache)})
    run = subprocess.run(
        [str(python), "-m", "pytest", "tests/blender", "-p", "no:cacheprovider", f"--junitxml={junit}",
         f"--ignore={Path(__file__).relative_to(ROOT)}"],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=3600)   # only stops a hang
    output = run.stdout + run.stderr
    assert f"bpy {LTS[series]}" in output, output[-3000:]           # the header names the bpy that ran
    counts = summary_counts(output)
    results = outcomes(junit)
    bad = {test: message for test, (outcome, message) in results.items() if outcome in ("failed", "error")}
    assert not bad, f"under bpy {LTS[series]}:\n" + "\n".join(f"{t}: {m}" for t, m in bad.items())
    passed = [t for t, (outcome, _) in results.items() if outcome == "passed"]
    skipped = {t: m for t, (outcome, m) in results.items() if outcome == "skipped"}
    assert counts.get("passed") == len(passed) > 50 and not counts.get("failed") and not counts.get("errors")
    # with the third-party data here every test runs, as it does in this process; without, those needing it skip
    assert not skipped or not SHARED_DATA.exists(), skipped
    assert run.returncode == 0, output[-3000:]
