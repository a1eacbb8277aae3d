"""`python -m tram_engine.synth --out DIR ...`: the `tram synth` command on its own."""

import argparse
import sys

from .generate import add_cli


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tram_engine.synth")
    add_cli(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["synth", *(sys.argv[1:] if argv is None else argv)])
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
