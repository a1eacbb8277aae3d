"""Batch conversion and the extension package, each in a fresh process as users run them."""

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

import bpy
from helpers.synthetic import random_result, write_official_folder
from tram_blender.ops.check_engine import check_engine
from tram_engine.contract import save_result

ROOT = Path(__file__).resolve().parents[2]


def _run(args, **kwargs):
    # The timeout only stops a hang: a loaded machine may take minutes.
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, cwd=ROOT, timeout=3600, **kwargs)


def test_batch_converts_many_inputs_and_reports_failures(tmp_path, rng):
    a = save_result(random_result(rng, num_frames=10), tmp_path / "alpha.npz")
    b_res = random_result(rng, num_frames=8, num_people=1)
    b_res.take = "beta"
    b = save_result(b_res, tmp_path / "beta.npz")
    folder = tmp_path / "results" / "gamma"
    write_official_folder(folder, rng)
    broken = tmp_path / "broken.npz"
    broken.write_bytes(b"PK\x03\x04 nope")
    out = _run(["-m", "tram_blender.batch", str(a), str(b), str(folder), str(broken), "--fps", "25",
                "--out", str(tmp_path / "out" / "{take}.blend"), "--fbx", str(tmp_path / "out" / "{take}.fbx"),
                "--bvh", str(tmp_path / "out" / "{take}.bvh")])
    assert out.returncode == 1, out.stdout + out.stderr
    lines = out.stdout.splitlines()
    assert sum(line.startswith("ok    ") for line in lines) == 3
    assert any(line.startswith("FAIL  ") and "broken.npz: not a readable result file" in line for line in lines)
    produced = sorted(p.name for p in (tmp_path / "out").iterdir())
    assert {"take.blend", "beta.blend", "gamma.blend", "take.fbx", "beta.fbx", "beta.bvh"} <= set(produced)
    assert "take_take_p0.bvh" in produced  # one BVH per person when a take has several


def test_batch_refuses_ambiguous_output_before_working(tmp_path, rng):
    a = save_result(random_result(rng, num_frames=5), tmp_path / "a.npz")
    out = _run(["-m", "tram_blender.batch", str(a), str(a), "--out", str(tmp_path / "one.blend")])
    assert out.returncode == 2 and "placeholder" in out.stderr
    assert not (tmp_path / "one.blend").exists()


def _batch(form, args, tmp_path):
    if form == "python -m":
        return _run(["-m", "tram_blender.batch", *args])
    # `blender -b --python <extension>/tram_blender/batch.py -- ARGS`: the bpy module has no such command line,
    # so the script runs as Blender runs it: by path, as __main__, its arguments after '--', no PYTHONPATH.
    driver = ("import runpy, sys; sys.argv = ['blender', '-b', '--python', 'batch.py', '--', "
              f"{', '.join(repr(a) for a in args)}]; "
              f"runpy.run_path({str(ROOT / 'tram_blender' / 'batch.py')!r}, run_name='__main__')")
    return _run(["-c", driver], env={"PYTHONPATH": "", "PATH": "/usr/bin:/bin",
                                   "BLENDER_USER_RESOURCES": str(tmp_path / "bl")})


@pytest.mark.parametrize("form", ["python -m", "blender --python"])
def test_batch_exit_code_is_the_outcome(tmp_path, rng, form):
    good = save_result(random_result(rng, num_frames=6, num_people=1), tmp_path / "a.npz")
    # with a glTF export, after which the bpy 4.2 module crashes at interpreter exit
    ok = _batch(form, [str(good), "--out", str(tmp_path / "a.blend"), "--gltf", str(tmp_path / "a.glb")], tmp_path)
    assert ok.returncode == 0 and "1 succeeded, 0 failed" in ok.stdout, ok.stdout + ok.stderr
    assert (tmp_path / "a.blend").stat().st_size > 10000 and (tmp_path / "a.glb").stat().st_size > 1000
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"PK\x03\x04 nope")
    failed = _batch(form, [str(bad), "--out", str(tmp_path / "b.blend")], tmp_path)
    assert failed.returncode == 1 and "0 succeeded, 1 failed" in failed.stdout, failed.stdout + failed.stderr
    assert not (tmp_path / "b.blend").exists()


def test_manifest_validates_and_zip_installs_into_blender(tmp_path):
    dist = tmp_path / "dist"
    built = _run([str(ROOT / "scripts" / "build_extension.py"), "--output-dir", str(dist)])
    assert built.returncode == 0, built.stdout + built.stderr
    assert "Success parsing TOML" in built.stdout
    zips = list(dist.glob("*.zip"))
    names = zipfile.ZipFile(zips[0]).namelist()
    assert "blender_manifest.toml" in names and "tram_blender/scene/build.py" in names
    assert not any(n.startswith(("tests/", ".venv/", "scripts/")) for n in names)
    script = (
        "import bpy, sys\n"
        f"bpy.ops.extensions.package_install_files(filepath={str(zips[0])!r}, repo='user_default',"
        " enable_on_install=True)\n"
        "import addon_utils\n"
        "assert hasattr(bpy.ops.tram, 'import_result') and bpy.ops.tram.import_result.poll()\n"
        "mod = sys.modules['bl_ext.user_default.tram_blender.tram_blender._engine']\n"
        "print('engine', mod.contract.__name__)\n"
        "print('blender', bpy.app.version_string)\n"
        "print('torch loaded', 'torch' in sys.modules)\n"
    )
    out = _run(["-c", script], env={"BLENDER_USER_RESOURCES": str(tmp_path / "bl"), "PATH": "/usr/bin:/bin"})
    assert out.returncode == 0, out.stdout + out.stderr
    assert "engine bl_ext.user_default.tram_blender.tram_engine.contract" in out.stdout
    assert "torch loaded False" in out.stdout
    assert f"blender {bpy.app.version_string}\n" in out.stdout    # 4.2 LTS, 4.5 LTS, 5.0: this process's bpy


def test_check_engine_reports_the_real_engine():
    ok, text = check_engine(sys.executable)
    assert ok, text
    assert text.startswith("tram_engine 0.1.0") and "numpy: 1." in text and "paper/vimo: MISSING" in text
    ok, text = check_engine("/nonexistent/python3")
    assert not ok and "cannot run" in text


def test_extension_never_imports_torch():
    # unregistered before exit as Blender does: a class left registered crashes (4.2) or hangs (4.5) the bpy
    # module at interpreter exit
    code = ("import sys; sys.modules['torch'] = None; import bpy, tram_blender; tram_blender.register(); "
            "from tram_blender import batch; tram_blender.unregister(); print('ok')")
    out = _run(["-c", code])
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr
