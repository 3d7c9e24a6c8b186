"""`mot3d node NAME [ARGS...]`: run one node in this process (the same as `python -m nodes.NAME`)."""

from __future__ import annotations

import argparse


def add_parser(sub) -> None:
    p = sub.add_parser(
        "node",
        help="run one pipeline node (detector_replay, tracker, evaluator, ...)",
        add_help=False,
        description="Run one node; the arguments after NAME are the node's own (see `mot3d node NAME --help`).",
    )
    p.add_argument("name", help="node type: a folder of nodes/ with a node module")
    p.add_argument("node_args", nargs=argparse.REMAINDER, help="arguments of the node")
    p.set_defaults(func=run)


def run(args) -> int:
    import importlib

    from pipeline.errors import InputError
    from pipeline.launcher import available_nodes

    if args.name not in available_nodes():
        raise InputError(f"unknown node '{args.name}' (known: {', '.join(available_nodes())})")
    return importlib.import_module(f"nodes.{args.name}.node").main(args.node_args)
