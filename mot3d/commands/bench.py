"""`mot3d bench <what>`: benchmarks that print medians and ratios against a baseline.
Each benchmark is a module of `mot3d.benchmarks` with `add_arguments(parser)` and `run(args)`."""

from __future__ import annotations

from mot3d.benchmarks import ego, fleet, hosts, record, streaming, track
from mot3d.benchmarks import eval as eval_benchmark

BENCHMARKS = {
    "track": track,
    "eval": eval_benchmark,
    "pipeline": streaming,
    "ego": ego,
    "record": record,
    "hosts": hosts,
    "fleet": fleet,
}


def add_parser(sub) -> None:
    parser = sub.add_parser("bench", help="run a benchmark and print its figures")
    inner = parser.add_subparsers(dest="benchmark", required=True, metavar="WHAT")
    for name, module in BENCHMARKS.items():
        p = inner.add_parser(name, help=module.__doc__.strip().splitlines()[0])
        module.add_arguments(p)
        p.set_defaults(func=module.run)
