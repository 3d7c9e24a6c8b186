"""`mot3d compile`: the tracker's and the evaluator's compiled kernels into numba's on-disk cache,
once, at set-up (`make setup` runs it). A node compiles whatever is not cached yet at its first
start, before it announces itself: on a fresh machine the tracker's kernels took 51 s here, and a
replay waiting for the tracker gives up after 60 s (`--wait-timeout`): in one of three `make
test` runs in a fresh clone, the suite's first tracker (the bench fleet test's, started at load
0.8) took longer than that. Sources that change later are compiled again by their first user."""

from __future__ import annotations

import time


def add_parser(sub) -> None:
    p = sub.add_parser(
        "compile",
        help="compile the tracker's and the evaluator's kernels into numba's cache (make setup runs it)",
        description="Runs the tracker's and the evaluator's start-up warm-ups once, so that numba compiles "
        "their kernels into its on-disk cache (__pycache__ beside the sources) and no node's first start "
        "waits for the compiler.",
    )
    p.set_defaults(func=run)


def run(args) -> int:
    from nodes.evaluator.config import EvalConfig
    from nodes.evaluator.node import warm_up as warm_up_evaluator
    from nodes.tracker.core import TrackerConfig
    from nodes.tracker.node import warm_up as warm_up_tracker
    from pipeline.formats.dataset import CATEGORIES

    start = time.monotonic()
    warm_up_tracker([TrackerConfig.for_category(c) for c in CATEGORIES])
    tracker_s = time.monotonic() - start
    warm_up_evaluator(EvalConfig.from_mode("default"), [c.lower() for c in CATEGORIES])
    evaluator_s = time.monotonic() - start - tracker_s
    print(f"mot3d compile: the tracker's kernels in {tracker_s:.1f} s, the evaluator's in {evaluator_s:.1f} s")
    return 0
