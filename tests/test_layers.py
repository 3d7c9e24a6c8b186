"""The house's layers, from the imports themselves (parsed with `ast`, including imports inside
functions): `mot3d/` -> `nodes/` -> `pipeline/`, one way only; a node never imports another node;
the pure cores never reach zenoh, not even through the modules they import."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PURE_CORES = (
    "nodes.tracker.core",
    "nodes.tracker.kalman",
    "nodes.evaluator.engine",
    "nodes.evaluator.matching",
    "nodes.ego_motion.core",
    "nodes.ego_motion.lie",
)


def imported_modules(source: str, module: str) -> set[str]:
    """Absolute names of every module `source` imports (relative imports resolved against `module`)."""
    out = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = module.split(".")[: -node.level]
                base = ".".join([*parent, base] if base else parent)
            out.add(base)
            out.update(f"{base}.{alias.name}" for alias in node.names)
    return out


def layer_violations(module: str, imports: set[str]) -> list[str]:
    """What `module` may not import under the house rules."""
    top = module.split(".")[0]
    bad = []
    for name in sorted(imports):
        target = name.split(".")
        if top == "pipeline" and target[0] in ("nodes", "mot3d"):
            bad.append(f"{module} (runtime) imports {name}")
        elif top == "nodes" and target[0] == "mot3d":
            bad.append(f"{module} (a node) imports the application: {name}")
        elif top == "nodes" and target[0] == "nodes" and len(target) > 1 and target[1] != module.split(".")[1]:
            bad.append(f"{module} imports another node: {name}")
    return bad


def project_modules() -> dict[str, Path]:
    modules = {}
    for top in ("pipeline", "nodes", "mot3d"):
        for path in (REPO / top).rglob("*.py"):
            parts = path.relative_to(REPO).with_suffix("").parts
            modules[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return modules


def test_imports_run_one_way():
    modules = project_modules()
    assert {"pipeline.bus", "nodes.tracker.core", "mot3d.cli"} <= set(modules)
    bad = [
        v for name, path in modules.items() for v in layer_violations(name, imported_modules(path.read_text(), name))
    ]
    assert not bad, "\n".join(bad)


def test_pure_cores_never_reach_zenoh():
    modules = project_modules()

    def reach(name: str, seen: set[str]) -> set[str]:
        if name in seen or name not in modules:
            return seen
        seen.add(name)
        for imported in imported_modules(modules[name].read_text(), name):
            reach(imported, seen)
            reach(imported.rsplit(".", 1)[0], seen)  # `from a.b import c` reaches a.b
        return seen

    for core in PURE_CORES:
        assert core in modules, core
        reached = reach(core, set())
        tainted = [
            m for m in reached if any(i.split(".")[0] == "zenoh" for i in imported_modules(modules[m].read_text(), m))
        ]
        assert not tainted, f"{core} reaches zenoh through {tainted}"


@pytest.mark.parametrize(
    ("module", "source", "expected"),
    [
        ("pipeline.bus", "def f():\n    from nodes.tracker.core import Tracker\n", "runtime"),
        ("pipeline.formats.kitti", "import mot3d.cli\n", "runtime"),
        ("nodes.detector_replay.node", "from nodes.tracker.offline import load_sequence\n", "another node"),
        ("nodes.tracker.node", "from mot3d.dataset_run import RunOptions\n", "application"),
        ("nodes.tracker.node", "from . import core\nfrom ..evaluator import engine\n", "another node"),
    ],
)
def test_the_checker_catches_each_kind_of_violation(module, source, expected):
    bad = layer_violations(module, imported_modules(source, module))
    assert bad and all(expected in v for v in bad), bad


def test_the_checker_allows_the_layers_own_imports():
    assert not layer_violations(
        "nodes.tracker.node",
        imported_modules("from nodes.tracker import core\nimport pipeline.bus\n", "nodes.tracker.node"),
    )
    assert not layer_violations(
        "mot3d.cli", imported_modules("import nodes.tracker.core\nimport pipeline.bus\n", "mot3d.cli")
    )
