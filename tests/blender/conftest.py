import os
from pathlib import Path

import pytest

bpy = pytest.importorskip("bpy", reason="PyPI bpy 5.0.1 is needed for the Blender tests (scripts/setup.sh)")

# Set by test_blender_versions.py in the pytest it runs under an LTS bpy (see pytest_unconfigure).
EXIT_AFTER_SESSION = "TRAM_TESTS_EXIT_AFTER_SESSION"
# Also set there: the parent's engine_cache folder, so every Blender line of one run shares it.
ENGINE_CACHE = "TRAM_TESTS_ENGINE_CACHE"
_exit_status = [0]


def pytest_report_header(config):
    return f"bpy {bpy.app.version_string} ({os.path.dirname(bpy.__file__)})"


@pytest.fixture(scope="session")
def addon():
    import tram_blender

    tram_blender.register()
    yield tram_blender
    tram_blender.unregister()


@pytest.fixture(scope="session")
def engine_cache(tmp_path_factory):
    """TRAM_CACHE_DIR for the tests that run the real engine: one folder for the whole run, the LTS child
    runs included. The engine's work does not depend on bpy, so it is done once; the Blender lines after the
    first run the same engine child process, which resumes from its stage caches."""
    return Path(os.environ.get(ENGINE_CACHE) or tmp_path_factory.mktemp("engine-cache"))


@pytest.fixture
def clean_scene(addon):
    # read_homefile keeps registered classes (read_factory_settings would drop add-ons).
    bpy.ops.wm.read_homefile(use_empty=True)
    return bpy.context.scene


def pytest_sessionfinish(session, exitstatus):
    _exit_status[0] = int(exitstatus)


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config):
    # The bpy 4.2 module crashes at interpreter exit after a glTF export (4.5 hangs while a class is still
    # registered), which would hide pytest's own exit status: end the process once the reports are written.
    if os.environ.get(EXIT_AFTER_SESSION):
        from tram_blender.batch import exit_process

        exit_process(_exit_status[0])
