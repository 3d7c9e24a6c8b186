"""The launcher: runs the hub and the nodes of a launch file as child processes.

Launch file (YAML):

    params: {data: null, out: runs/kitti}   # optional: parameters, used as ${data} in any string value below;
                                   # null = no default (`mot3d launch FILE --param data=DIR` must give it)
    endpoint: tcp/127.0.0.1:7447   # hub endpoint; "auto" = a free port on 127.0.0.1
    log_dir: ${out}/logs           # optional: also write each node's output to <log_dir>/<name>.log
    out: ${out}                    # optional: `mot3d launch` writes the run's data_0/, metrics.json, ... there
    shutdown_timeout_s: 5          # after Ctrl-C / a failure: seconds before children are killed
    nodes:
      - name: tracker              # unique; the node's name on the bus (--name)
        node: tracker              # runs `python -m nodes.<node>`; a path ending in .py (relative to the
                                   # repository root, e.g. examples/noisy_detector.py) runs that program
        max_restarts: 2            # a node that exits non-zero is restarted this many times
        args: {categories: "Car,Pedestrian,Cyclist", mode: default}   # -> --categories ... --mode ...

The hub (a Zenoh router session) lives in the launcher process; nodes connect to it as clients.
Each node's output lines are printed prefixed with its name. The launch ends when every node
has exited by itself (nodes stop at the end of their streams), on Ctrl-C, or when a node failed
more often than it may be restarted; the exit code is non-zero in the last two cases.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from pipeline import bus
from pipeline import config as settings
from pipeline.errors import InputError
from pipeline.formats.text import read_text


@dataclass
class NodeSpec:
    name: str
    node: str
    args: dict[str, Any] = field(default_factory=dict)
    max_restarts: int = 2

    def command(self, endpoint: str) -> list[str]:
        cmd = (
            [sys.executable, str(program_path(self.node))]
            if self.node.endswith(".py")
            else [sys.executable, "-m", f"nodes.{self.node}"]
        )
        return cmd + settings.to_arguments(self.args) + ["--name", self.name, "--endpoint", endpoint]


@dataclass
class LaunchConfig:
    nodes: list[NodeSpec]
    endpoint: str = bus.DEFAULT_ENDPOINT
    log_dir: str | None = None
    shutdown_timeout_s: float = 5.0
    out: str | None = None  # where `mot3d launch` writes the run's outputs (data_0/, metrics.json, ...)
    params: dict[str, Any] = field(default_factory=dict)  # the values ${name} was replaced by

    def to_dict(self) -> dict:
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "nodes"}
        out["nodes"] = [{f.name: getattr(n, f.name) for f in fields(n)} for n in self.nodes]
        return out


PARAMETER = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_]*)\}")


def load_launch_file(
    path: str | os.PathLike, node_settings: Callable[[str], type] | None = None, params: dict[str, str] | None = None
) -> LaunchConfig:
    """A launch file, checked; with `node_settings` (node type -> its settings dataclass, given by
    the application, which knows the nodes) every node's `args` are checked against its settings.
    `params` override the values of the file's parameters."""
    import yaml

    path = str(path)
    try:
        raw = yaml.safe_load(read_text(path))
    except yaml.YAMLError as exc:
        line = getattr(getattr(exc, "problem_mark", None), "line", None)
        raise InputError(
            f"not valid YAML: {getattr(exc, 'problem', exc)}", path, None if line is None else line + 1
        ) from None
    return parse_launch_config(raw, path, node_settings, params)


def parse_launch_config(
    raw: Any,
    path: str = "<launch config>",
    node_settings: Callable[[str], type] | None = None,
    params: dict[str, str] | None = None,
) -> LaunchConfig:
    if not isinstance(raw, dict):
        raise InputError("a launch file is a mapping with a 'nodes' list", path)
    _check_keys(raw, {f.name for f in fields(LaunchConfig)}, path, "launch file")
    values = _parameters(raw.get("params"), params or {}, path)
    raw = {key: value if key == "params" else _substitute(value, values, path, key) for key, value in raw.items()}
    if not isinstance(raw.get("nodes"), list) or not raw["nodes"]:
        raise InputError("'nodes' must be a non-empty list", path)
    nodes = []
    for i, entry in enumerate(raw["nodes"]):
        where = f"nodes[{i}]"
        if not isinstance(entry, dict) or "node" not in entry:
            raise InputError(f"{where} must be a mapping with at least 'node'", path)
        _check_keys(entry, {f.name for f in fields(NodeSpec)}, path, where)
        if not isinstance(entry.get("args", {}), dict):
            raise InputError(f"{where}.args must be a mapping of option -> value", path)
        nodes.append(
            NodeSpec(
                name=str(entry.get("name", entry["node"])),
                node=str(entry["node"]),
                args=dict(entry.get("args") or {}),
                max_restarts=int(entry.get("max_restarts", 2)),
            )
        )
    names = [n.name for n in nodes]
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise InputError(f"node names must be unique: {', '.join(duplicates)}", path)
    known = available_nodes()
    unknown = sorted({n.node for n in nodes if not n.node.endswith(".py")} - set(known))
    if unknown:
        raise InputError(f"unknown node type(s) {', '.join(unknown)} (known: {', '.join(known)})", path)
    missing = sorted({n.node for n in nodes if n.node.endswith(".py") and not program_path(n.node).is_file()})
    if missing:
        raise InputError(
            f"program(s) not found: {', '.join(missing)} (paths are relative to {program_path('.')})", path
        )
    for i, spec in enumerate(nodes):
        if node_settings is not None and not spec.node.endswith(".py"):
            try:
                settings.from_mapping(
                    node_settings(spec.node), spec.args, f"nodes[{i}] (name {spec.name}, node {spec.node}) args"
                )
            except ValueError as exc:
                raise InputError(str(exc), path) from None
    return LaunchConfig(
        nodes=nodes,
        endpoint=str(raw.get("endpoint", bus.DEFAULT_ENDPOINT)),
        log_dir=raw.get("log_dir"),
        shutdown_timeout_s=float(raw.get("shutdown_timeout_s", 5.0)),
        out=raw.get("out"),
        params=values,
    )


def _parameters(declared: Any, given: dict[str, str], path: str) -> dict[str, Any]:
    """The file's `params` (name -> default, None = none) with the given values applied."""
    if declared is None:
        declared = {}
    if not isinstance(declared, dict) or not all(
        isinstance(k, str) and PARAMETER.fullmatch(f"${{{k}}}") for k in declared
    ):
        raise InputError("'params' must map parameter names (letters, digits, _) to default values or null", path)
    unknown = sorted(set(given) - set(declared))
    if unknown:
        known = ", ".join(sorted(declared)) or "none"
        raise InputError(f"unknown parameter(s) {', '.join(unknown)} (this launch file declares: {known})", path)
    return {**declared, **given}


def _substitute(value: Any, params: dict[str, Any], path: str, where: str) -> Any:
    """`value` with every ${name} in its strings replaced by the parameter's value."""
    if isinstance(value, dict):
        return {k: _substitute(v, params, path, f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, list):
        return [_substitute(v, params, path, f"{where}[{i}]") for i, v in enumerate(value)]
    if not isinstance(value, str):
        return value

    def one(match: re.Match) -> str:
        name = match.group(1)
        if name not in params:
            known = ", ".join(sorted(params)) or "none"
            raise InputError(f"{where}: unknown parameter ${{{name}}} (declared in 'params': {known})", path)
        if params[name] is None:
            raise InputError(f"{where}: parameter '{name}' has no value: pass --param {name}=VALUE", path)
        return str(params[name])

    return PARAMETER.sub(one, value)


def _check_keys(mapping: dict, allowed: set, path: str, where: str) -> None:
    unknown = sorted(set(map(str, mapping)) - allowed)
    if unknown:
        raise InputError(
            f"unknown key(s) {', '.join(unknown)} in {where} (allowed: {', '.join(sorted(allowed))})", path
        )


def program_path(node: str) -> Path:
    """A node given as a program (`node: examples/noisy_detector.py`): relative to the repository root."""
    return Path(__file__).resolve().parents[1] / node


def available_nodes() -> list[str]:
    """Node types: the folders under nodes/ that have a runnable node module."""
    root = Path(__file__).resolve().parents[1] / "nodes"
    return sorted(p.name for p in root.iterdir() if (p / "__main__.py").is_file())


def _die_with_parent() -> None:
    """In the child before exec (Linux): SIGTERM when the launcher dies, so no node outlives it."""
    import ctypes

    PR_SET_PDEATHSIG = 1
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


@dataclass
class ChildState:
    spec: NodeSpec
    process: subprocess.Popen | None = None
    restarts: int = 0
    exit_code: int | None = None
    failed: bool = False


class Launcher:
    def __init__(self, config: LaunchConfig, hub=None, echo: bool = True):
        self.config = config
        self.endpoint = bus.free_endpoint() if config.endpoint == "auto" else config.endpoint
        self.hub = hub
        self.echo = echo
        self.children = {spec.name: ChildState(spec) for spec in config.nodes}
        self.events: list[str] = []  # what happened, in order (also printed)
        self._log_files = {}
        self._pumps: list[threading.Thread] = []
        self._print_lock = threading.Lock()
        self._stopping = False
        self.on_start = None  # called in a thread once every child was started

    # -- children --------------------------------------------------------------------------
    def _start(self, child: ChildState) -> None:
        env = dict(os.environ, PYTHONUNBUFFERED="1", **{bus.RESTARTS_ENV: str(child.restarts)})
        child.process = subprocess.Popen(
            child.spec.command(self.endpoint),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            env=env,
            text=True,
            bufsize=1,
            start_new_session=True,
            preexec_fn=_die_with_parent,
        )
        child.exit_code = None
        pump = threading.Thread(target=self._pump, args=(child.spec.name, child.process.stdout), daemon=True)
        pump.start()
        self._pumps.append(pump)
        self._event(
            f"started {child.spec.name} (pid {child.process.pid}{f', restart {child.restarts}' if child.restarts else ''})"
        )

    def _pump(self, name: str, stream) -> None:
        for line in stream:
            self.emit(name, line.rstrip("\n"))

    def emit(self, name: str, line: str) -> None:
        """One output line of `name` (a node, the launcher, or a program run beside them): printed with
        its prefix and appended to <log_dir>/<name>.log."""
        with self._print_lock:
            if self.echo:
                print(f"[{name}] {line}", flush=True)
            log = self._log_files.get(name)
            if log is None and self.config.log_dir:
                Path(self.config.log_dir).mkdir(parents=True, exist_ok=True)
                log = self._log_files[name] = open(Path(self.config.log_dir) / f"{name}.log", "a")
            if log is not None:
                log.write(line + "\n")
                log.flush()

    def _event(self, text: str) -> None:
        self.events.append(text)
        self.emit("launcher", text)

    # -- running ---------------------------------------------------------------------------
    def run(self) -> int:
        """Start everything and supervise until the end; return the exit code."""
        own_hub = self.hub is None
        if own_hub:
            self.hub = bus.open_hub(self.endpoint)
        self._event(f"hub listening on {self.endpoint}")
        try:
            for child in self.children.values():
                self._start(child)
            if self.on_start is not None:
                threading.Thread(target=self.on_start, daemon=True).start()
            return self._supervise()
        except KeyboardInterrupt:
            self._event("interrupted: shutting down")
            self.shutdown()
            return 130
        finally:
            self.shutdown()
            if own_hub:
                self.hub.close()
            for pump in self._pumps:
                pump.join(timeout=2.0)
            for log in self._log_files.values():
                log.close()

    def _supervise(self) -> int:
        while True:
            running = 0
            for child in self.children.values():
                if child.process is None or child.exit_code is not None:
                    continue
                code = child.process.poll()
                if code is None:
                    running += 1
                    continue
                child.exit_code = code
                if code == 0:
                    self._event(f"{child.spec.name} finished")
                elif child.restarts < child.spec.max_restarts:
                    child.restarts += 1
                    self._event(
                        f"{child.spec.name} exited with code {code}: restarting ({child.restarts}/{child.spec.max_restarts})"
                    )
                    self._start(child)
                    running += 1
                else:
                    child.failed = True
                    self._event(
                        f"{child.spec.name} failed with code {code} (restarted {child.restarts} time(s)): shutting down"
                    )
                    self.shutdown()
                    return 1
            if running == 0:
                return 0
            time.sleep(0.05)

    def shutdown(self) -> None:
        """Ctrl-C to every running child (its session closes cleanly), then kill after the timeout."""
        if self._stopping:
            return
        self._stopping = True
        live = [c for c in self.children.values() if c.process is not None and c.process.poll() is None]
        for child in live:
            os.killpg(child.process.pid, signal.SIGINT)
        deadline = time.monotonic() + self.config.shutdown_timeout_s
        for child in live:
            try:
                child.process.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(child.process.pid, signal.SIGKILL)
                child.process.wait()
                self._event(f"{child.spec.name} did not stop within {self.config.shutdown_timeout_s:.0f} s: killed")
            child.exit_code = child.process.returncode

    def pid(self, name: str) -> int | None:
        process = self.children[name].process
        return None if process is None else process.pid
