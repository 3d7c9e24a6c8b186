"""The `mot3d` command line. Each sub-command lives in its own module under `pipeline.commands`
and exposes `add_parser(subparsers)`; heavy imports happen inside the command's `run`."""
from __future__ import annotations

import argparse
import importlib
import sys

from pipeline.errors import InputError

# sub-command name -> module in pipeline.commands
COMMANDS = {
    "synth": "synth",
    "track": "track",
    "eval": "eval",
    "bench": "bench",
    "demo": "demo",
    "record": "record",
    "replay": "replay",
    "monitor": "monitor",
    "launch": "launch",
    "run": "run",
    "node": "node",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mot3d", description="3D multi-object tracking (AB3DMOT) as a streaming pipeline")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module_name in COMMANDS.values():
        try:
            module = importlib.import_module(f"pipeline.commands.{module_name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"pipeline.commands.{module_name}":
                continue  # command not built yet
            raise
        module.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except InputError as exc:
        print(f"mot3d {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
