"""The `mot3d` command line. Each sub-command lives in its own module under `mot3d.commands`
and exposes `add_parser(subparsers)`; heavy imports happen inside the command's `run`, so
`mot3d --help` stays fast."""

from __future__ import annotations

import argparse
import sys

from mot3d.commands import (
    bench,
    certs,
    conformance,
    demo,
    launch,
    monitor,
    node,
    record,
    replay,
    run,
    synth,
    track,
    tune,
    viz,
)
from mot3d.commands import compile as compile_command
from mot3d.commands import eval as eval_command
from pipeline.errors import InputError

COMMANDS = (
    synth,
    track,
    eval_command,
    tune,
    viz,
    bench,
    demo,
    record,
    replay,
    monitor,
    launch,
    run,
    conformance,
    node,
    certs,
    compile_command,
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mot3d", description="3D multi-object tracking (AB3DMOT) as a streaming pipeline"
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in COMMANDS:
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
