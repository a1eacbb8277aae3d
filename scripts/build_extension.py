"""Validate the manifest and build the Blender extension zip into dist/.

Uses the extension CLI that ships inside the PyPI bpy wheel (the same code as
`blender --command extension build`), so no Blender binary is needed.
  .venv/bin/python scripts/build_extension.py [--output-dir dist]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def blender_ext_cli() -> Path:
    import bpy

    return Path(bpy.utils.system_resource("SCRIPTS")) / "addons_core" / "bl_pkg" / "cli" / "blender_ext.py"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--output-dir", default=str(ROOT / "dist"))
    args = p.parse_args(argv)
    cli = blender_ext_cli()
    out = Path(args.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    for cmd in (["validate", str(ROOT)], ["build", "--source-dir", str(ROOT), "--output-dir", str(out)]):
        done = subprocess.run([sys.executable, str(cli), *cmd])
        if done.returncode != 0:
            return done.returncode
    return 0


if __name__ == "__main__":
    sys.exit(main())
