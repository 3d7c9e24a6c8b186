"""`mot3d bench <what>`: benchmarks that print medians and ratios against a baseline.
Each benchmark is a module `pipeline.benchmarks.<what>` with `add_arguments(parser)` and `run(args)`."""
from __future__ import annotations

import importlib

BENCHMARKS = ("track", "eval", "pipeline", "ego", "record")


def add_parser(sub) -> None:
    parser = sub.add_parser("bench", help="run a benchmark and print its figures")
    inner = parser.add_subparsers(dest="benchmark", required=True, metavar="WHAT")
    for name in BENCHMARKS:
        try:
            module = importlib.import_module(f"pipeline.benchmarks.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"pipeline.benchmarks.{name}":
                continue
            raise
        p = inner.add_parser(name, help=(module.__doc__ or "").strip().splitlines()[0] if module.__doc__ else None)
        module.add_arguments(p)
        p.set_defaults(func=module.run)
