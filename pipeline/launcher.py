"""The launcher: runs the hub and the nodes of a launch file as child processes.

Launch file (YAML):

    endpoint: tcp/127.0.0.1:7447   # hub endpoint; "auto" = a free port on 127.0.0.1
    log_dir: runs/logs             # optional: also write each node's output to <log_dir>/<name>.log
    shutdown_timeout_s: 5          # after Ctrl-C / a failure: seconds before children are killed
    stall_timeout_s: 120           # no node made progress for this long: stop everything, exit code 1
    nodes:
      - name: tracker              # unique; the node's name on the bus (--name)
        node: tracker              # runs `python -m nodes.<node>`; a path ending in .py (relative to the
                                   # repository root, e.g. examples/noisy_detector.py) runs that program
        max_restarts: 2            # a node that exits non-zero is restarted this many times
        args: {categories: "Car,Pedestrian,Cyclist", mode: default}   # -> --categories ... --mode ...

The hub (a Zenoh router session) lives in the launcher process; nodes connect to it as clients.
The launcher also runs the hub's state store (pipeline/state_store.py: the snapshots restarted
nodes resume from). Each node's output lines are printed prefixed with its name. The launch ends
when every node has exited by itself (nodes stop at the end of their streams), on Ctrl-C or
SIGTERM (exit code 130 / 143), when a node failed more often than it may be restarted, or when no
node made progress (no message received or published, per their health messages) for
`stall_timeout_s` (exit code 1 in the last two cases, with a report of each node's state).

Children never outlive the launcher: each gets SIGTERM from the kernel when the launcher dies
(PR_SET_PDEATHSIG, even on SIGKILL), also watches its parent pid (MOT3D_LAUNCHER_PID), and ends
hard if it has not exited STOP_GRACE_S after being told to stop (pipeline/bus.py).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from pipeline import bus, codecs
from pipeline import config as settings
from pipeline.errors import InputError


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
    stall_timeout_s: float = 120.0

    def to_dict(self) -> dict:
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "nodes"}
        out["nodes"] = [{f.name: getattr(n, f.name) for f in fields(n)} for n in self.nodes]
        return out


def load_launch_file(path: str | os.PathLike, node_settings: Callable[[str], type] | None = None) -> LaunchConfig:
    """A launch file, checked; with `node_settings` (node type -> its settings dataclass, given by
    the application, which knows the nodes) every node's `args` are checked against its settings."""
    import yaml

    path = str(path)
    try:
        with open(path) as f:
            raw = yaml.safe_load(f)
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror}", path) from None
    except yaml.YAMLError as exc:
        line = getattr(getattr(exc, "problem_mark", None), "line", None)
        raise InputError(
            f"not valid YAML: {getattr(exc, 'problem', exc)}", path, None if line is None else line + 1
        ) from None
    return parse_launch_config(raw, path, node_settings)


def parse_launch_config(
    raw: Any, path: str = "<launch config>", node_settings: Callable[[str], type] | None = None
) -> LaunchConfig:
    if not isinstance(raw, dict):
        raise InputError("a launch file is a mapping with a 'nodes' list", path)
    _check_keys(raw, {f.name for f in fields(LaunchConfig)}, path, "launch file")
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
                    node_settings(spec.node), spec.args, f"nodes[{i}] ({spec.name}, a {spec.node}) args"
                )
            except ValueError as exc:
                raise InputError(str(exc), path) from None
    return LaunchConfig(
        nodes=nodes,
        endpoint=str(raw.get("endpoint", bus.DEFAULT_ENDPOINT)),
        log_dir=raw.get("log_dir"),
        shutdown_timeout_s=float(raw.get("shutdown_timeout_s", 5.0)),
        stall_timeout_s=float(raw.get("stall_timeout_s", 120.0)),
    )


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


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM, raised in the main thread by `handle_stop_signals`."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def handle_stop_signals() -> None:
    """SIGINT and SIGTERM (what `timeout` and container stops send) both stop a launch the same
    way: the first raises Interrupted in the main thread; later ones are ignored, so that the
    shutdown and the report the first one started can finish."""
    fired = threading.Event()

    def on_signal(signum, frame) -> None:
        if fired.is_set():
            return
        fired.set()
        raise Interrupted(signum)

    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, on_signal)


def exit_code_of(interrupt: KeyboardInterrupt) -> int:
    """130 for Ctrl-C, 128 + the signal number for the others (143 for SIGTERM)."""
    return 128 + getattr(interrupt, "signum", signal.SIGINT)


class ProgressWatch:
    """Follows the nodes' health messages on the hub: when did any node last make progress (a
    message received or published; running metrics and health messages, which flow while
    everything else waits, do not count)?"""

    NOT_PROGRESS = (codecs.Metrics.SCHEMA, codecs.Health.SCHEMA)

    def __init__(self, session):
        import zenoh

        self._lock = threading.Lock()
        self.last_progress = time.monotonic()
        self.health: dict[str, tuple[float, Any]] = {}  # node -> (when, its last health message)
        self._totals: dict[str, int] = {}
        self._subscriber = session.declare_subscriber(
            f"{bus.HEALTH_PREFIX}/*", zenoh.handlers.Callback(self._on_health, indirect=False)
        )

    def progressed(self) -> None:
        with self._lock:
            self.last_progress = time.monotonic()

    def _on_health(self, sample) -> None:
        try:
            health = codecs.decode(codecs.Health, sample.payload.to_bytes())
        except codecs.MessageError:
            return
        total = sum(n for schema, n in health.received.items() if schema not in self.NOT_PROGRESS) + sum(
            n for schema, n in health.published.items() if schema not in self.NOT_PROGRESS
        )
        now = time.monotonic()
        with self._lock:
            self.health[health.node] = (now, health)
            if self._totals.get(health.node) != total:
                self._totals[health.node] = total
                self.last_progress = now

    def idle_s(self) -> float:
        with self._lock:
            return time.monotonic() - self.last_progress

    def close(self) -> None:
        self._subscriber.undeclare()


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
        self.interrupted: str | None = None  # SIGINT / SIGTERM, when that ended the launch
        self.stalled: str | None = None  # the report, when no progress ended the launch
        self.failed: str | None = None  # the node that failed more often than it may be restarted
        self.log_errors: list[tuple[str, OSError]] = []  # log files that could not be written
        self._progress: ProgressWatch | None = None

    # -- children --------------------------------------------------------------------------
    def _start(self, child: ChildState) -> None:
        env = dict(
            os.environ,
            PYTHONUNBUFFERED="1",
            **{bus.RESTARTS_ENV: str(child.restarts), bus.LAUNCHER_PID_ENV: str(os.getpid())},
        )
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
        if self._progress is not None:
            self._progress.progressed()
        self._event(
            f"started {child.spec.name} (pid {child.process.pid}{f', restart {child.restarts}' if child.restarts else ''})"
        )

    def _pump(self, name: str, stream) -> None:
        for line in stream:
            self._emit(name, line.rstrip("\n"))

    def _emit(self, name: str, line: str) -> None:
        """Echo a node's line and append it to its log file. A log that cannot be written (a full
        disk) is given up, said once, and remembered in `log_errors`: the pump goes on reading,
        so the node never blocks on a full pipe."""
        with self._print_lock:
            if self.echo:
                print(f"[{name}] {line}", flush=True)
            log = self._log_files.get(name)
            try:
                if log is None and self.config.log_dir and name not in self._log_files:
                    Path(self.config.log_dir).mkdir(parents=True, exist_ok=True)
                    log = self._log_files[name] = open(Path(self.config.log_dir) / f"{name}.log", "a")
                if log is not None:
                    log.write(line + "\n")
                    log.flush()
            except OSError as exc:
                self._log_files[name] = None
                path = str(Path(self.config.log_dir) / f"{name}.log")
                self.log_errors.append((path, exc))
                print(f"[launcher] cannot write {path}: {exc.strerror or exc}", file=sys.stderr, flush=True)

    def _event(self, text: str) -> None:
        self.events.append(text)
        self._emit("launcher", text)

    # -- running ---------------------------------------------------------------------------
    def run(self) -> int:
        """Start everything and supervise until the end; return the exit code."""
        from pipeline.state_store import StateStore

        own_hub = self.hub is None
        if own_hub:
            self.hub = bus.open_hub(self.endpoint)
        self._event(f"hub listening on {self.endpoint}")
        store = StateStore(self.hub)
        self._progress = ProgressWatch(self.hub)
        try:
            for child in self.children.values():
                self._start(child)
            if self.on_start is not None:
                threading.Thread(target=self.on_start, daemon=True).start()
            return self._supervise()
        except KeyboardInterrupt as exc:
            self.interrupted = signal.Signals(getattr(exc, "signum", signal.SIGINT)).name
            self._event(f"interrupted ({self.interrupted}): shutting down")
            self.shutdown()
            return exit_code_of(exc)
        finally:
            self.shutdown()
            self._progress.close()
            store.close()
            if own_hub:
                self.hub.close()
            for pump in self._pumps:
                pump.join(timeout=2.0)
            for log in self._log_files.values():
                if log is not None:
                    try:
                        log.close()
                    except OSError:
                        pass  # its last lines could not be written either: in log_errors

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
                    self.failed = child.spec.name
                    self._event(
                        f"{child.spec.name} failed with code {code} (restarted {child.restarts} time(s)): shutting down"
                    )
                    self.shutdown()
                    return 1
                self._progress.progressed()
            if running == 0:
                return 0
            if self._progress.idle_s() > self.config.stall_timeout_s:
                self.stalled = self.stall_report()
                self._event(self.stalled + ": shutting down")
                self.shutdown()
                return 1
            time.sleep(0.05)

    def stall_report(self) -> str:
        """What each running node was doing when the launch stalled."""
        parts = []
        for name, child in self.children.items():
            if child.process is None or child.process.poll() is not None:
                continue
            seen = self._progress.health.get(name)
            last = f"last health {time.monotonic() - seen[0]:.0f} s ago" if seen else "no health message yet"
            parts.append(f"{name} (pid {child.process.pid}, {_process_state(child.process.pid)}, {last})")
        return f"no node made progress for {self.config.stall_timeout_s:.0f} s: " + "; ".join(parts)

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

    def pids(self) -> dict[str, int]:
        """The pid of every node process started, by node (the last one of a restarted node)."""
        return {name: c.process.pid for name, c in self.children.items() if c.process is not None}

    def pid(self, name: str) -> int | None:
        process = self.children[name].process
        return None if process is None else process.pid


def _process_state(pid: int) -> str:
    """The kernel's state of a process (running, sleeping, stopped, ...), from /proc."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            state = f.read().rsplit(")", 1)[1].split()[0]
    except OSError:
        return "gone"
    return {
        "R": "running",
        "S": "sleeping",
        "D": "in uninterruptible I/O",
        "T": "stopped",
        "t": "stopped",
        "Z": "exited",
    }.get(state, state)
