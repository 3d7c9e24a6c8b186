"""`mot3d` starts cheaply: importing the command line and building its parser (every command's
options, what `mot3d --help` and each command do first) loads none of the project's dependencies
(numpy, zenoh, foxglove-sdk, scipy, numba, matplotlib, ...); a command imports them in its `run`
(mot3d/cli.py). Measured with -X importtime, median of 11: `import mot3d.cli` took 0.24 s while
the viewer's settings pulled numpy and the codecs in, 0.11 s without."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from importlib.metadata import packages_distributions, requires
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
LOADED_BY_THE_PARSER = "import json, sys, mot3d.cli; mot3d.cli.build_parser(); print(json.dumps(sorted(sys.modules)))"


def _distribution(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()  # PEP 503: PyYAML == pyyaml, kiss_icp == kiss-icp


def dependency_modules() -> dict[str, str]:
    """Top-level module -> distribution, for each of mot3d's installed dependencies (not its extras)."""
    wanted = {_distribution(re.match(r"[A-Za-z0-9._-]+", r).group()) for r in requires("mot3d") if "extra ==" not in r}
    return {
        module: dist
        for module, dists in packages_distributions().items()
        for dist in dists
        if _distribution(dist) in wanted
    }


def test_building_the_command_line_loads_none_of_the_dependencies():
    dependencies = dependency_modules()
    assert {"numpy", "zenoh", "foxglove", "scipy", "numba", "matplotlib"} <= set(dependencies)
    done = subprocess.run(
        [sys.executable, "-c", LOADED_BY_THE_PARSER], cwd=REPO, capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, done.stderr
    loaded = json.loads(done.stdout)
    assert "mot3d.commands.run" in loaded and "nodes.viewer.settings" in loaded  # the parser was built
    heavy = sorted({m.split(".")[0] for m in loaded} & set(dependencies))
    assert heavy == [], {m: dependencies[m] for m in heavy}


def test_mot3d_compile_puts_the_kernels_in_numbas_cache():
    """`make setup` runs it, so that no node's first start waits for numba's compiler: afterwards
    the tracker's frame kernel is in numba's on-disk cache beside its source."""
    done = subprocess.run([sys.executable, "-m", "mot3d.cli", "compile"], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout + done.stderr
    assert re.fullmatch(
        r"mot3d compile: the tracker's kernels in \d+\.\d s, the evaluator's in \d+\.\d s\n", done.stdout
    )
    assert list((REPO / "nodes" / "tracker" / "__pycache__").glob("steps.stream_frame-*.nbi"))


def test_a_tracker_whose_warm_up_took_long_says_it_compiled_and_what_runs_that_ahead(monkeypatch, caplog):
    """A tracker starting on a stale numba cache compiles its kernels in its warm-up (about a
    minute), before it announces itself: its log says so. Here the threshold is lowered so that
    the cached warm-up (about 0.5 s) counts as long."""
    from nodes.tracker import node as tracker_node
    from nodes.tracker.settings import TrackerNodeConfig
    from pipeline import bus

    endpoint = bus.free_endpoint()
    hub = bus.open_hub(endpoint)
    node = bus.BusNode("tracker", endpoint, announce=False)
    try:
        logic = tracker_node.TrackerNode(TrackerNodeConfig(endpoint=endpoint, keep_warm_ms=0), node)
        monkeypatch.setattr(tracker_node, "SLOW_WARM_UP_S", 0.0)
        with caplog.at_level("WARNING", logger="mot3d.tracker"):
            logic.subscribe()
    finally:
        node.close()
        hub.close()
    warnings = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert len(warnings) == 1 and re.fullmatch(
        r"warm-up took \d+ s: numba compiled the kernels \(its cache was missing or stale; "
        r"`mot3d compile` does this once, before any node starts\)",
        warnings[0],
    ), warnings
