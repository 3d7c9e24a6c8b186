"""The launcher: runs the hub and the nodes of a launch file as child processes.

Launch file (YAML):

    params: {data: null, out: runs/kitti}   # optional: parameters, used as ${data} in any string value below;
                                   # null = no default (`mot3d launch FILE --param data=DIR` must give it)
    endpoint: tcp/127.0.0.1:7447   # hub endpoint; "auto" = a free port on 127.0.0.1
    log_dir: ${out}/logs           # optional: also write each node's output to <log_dir>/<name>.log
    out: ${out}                    # optional: `mot3d launch` writes the run's data_0/, metrics.json, ... there
    shutdown_timeout_s: 5          # after Ctrl-C / a failure: seconds before children are killed
    stall_timeout_s: 120           # no node made progress for this long: stop everything, exit code 1
    nodes:
      - name: tracker              # unique; the node's name on the bus (--name)
        node: tracker              # runs `python -m nodes.<node>`; a path ending in .py (relative to the
                                   # repository root, e.g. examples/noisy_detector.py) runs that program
        max_restarts: 2            # a node that exits non-zero is restarted this many times
        args: {categories: "Car,Pedestrian,Cyclist", mode: default}   # -> --categories ... --mode ...
        replicas: 2                # optional: nodes tracker_0, tracker_1 ...
        shards: ["0000,0002", "0003,0004"]   # ... replica i with --streams shards[i]; "tracker" in other
                                   # nodes' node-list settings (wait_for, tracks_from) stands for all of them
        host: perception           # with `hosts` (pipeline/hosts.py): the host it runs on
        access: {publishes: [...]} # with `security`, for a program node: its keys (pipeline/roles.py)
    hosts: {lidar: 10.231.0.1, perception: 10.231.0.2}   # optional, with port, lease_s, security: pipeline/hosts.py

The hub (a Zenoh router session) lives in the launcher process; nodes connect to it as clients.
With `hosts`, one launcher runs per host (`Launcher(config, host=NAME)`): that host's router and nodes.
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

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from pipeline import bus, codecs, roles
from pipeline import config as settings
from pipeline.errors import InputError
from pipeline.formats.text import read_text
from pipeline.hosts import HostsConfig, HostWatch


@dataclass
class NodeSpec:
    name: str
    node: str
    args: dict[str, Any] = field(default_factory=dict)
    max_restarts: int = 2
    host: str | None = None  # with the launch file's `hosts`: the host it runs on
    access: dict[str, list[str]] | None = None  # its keys (roles.Access fields), for the access control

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
    hosts: HostsConfig = field(default_factory=HostsConfig)
    out: str | None = None  # where `mot3d launch` writes the run's outputs (data_0/, metrics.json, ...)
    params: dict[str, Any] = field(default_factory=dict)  # the values ${name} was replaced by

    def to_dict(self) -> dict:
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("nodes", "hosts")}
        out["nodes"] = [{f.name: getattr(n, f.name) for f in fields(n)} for n in self.nodes]
        if self.hosts.hosts:
            out.update(hosts=self.hosts.hosts, port=self.hosts.port, lease_s=self.hosts.lease_s)
            if self.hosts.certs:
                out["security"] = {"certs": self.hosts.certs}
        return out

    def nodes_of(self, host: str | None) -> list[NodeSpec]:
        """The nodes one host runs (all of them without `hosts`)."""
        return [n for n in self.nodes if host is None or n.host == host]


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
    _check_keys(raw, {f.name for f in fields(LaunchConfig)} | HOST_KEYS, path, "launch file")
    values = _parameters(raw.get("params"), params or {}, path)
    raw = {key: value if key == "params" else _substitute(value, values, path, key) for key, value in raw.items()}
    try:
        hosts = HostsConfig.parse({k: v for k, v in raw.items() if k in HOST_KEYS}, "launch file")
    except ValueError as exc:
        raise InputError(str(exc), path) from None
    if not isinstance(raw.get("nodes"), list) or not raw["nodes"]:
        raise InputError("'nodes' must be a non-empty list", path)
    nodes: list[NodeSpec] = []
    replicated: dict[str, list[str]] = {}  # name -> its replicas' names
    for i, entry in enumerate(raw["nodes"]):
        where = f"nodes[{i}]"
        if not isinstance(entry, dict) or "node" not in entry:
            raise InputError(f"{where} must be a mapping with at least 'node'", path)
        _check_keys(entry, {f.name for f in fields(NodeSpec)} | REPLICA_KEYS, path, where)
        if not isinstance(entry.get("args", {}), dict):
            raise InputError(f"{where}.args must be a mapping of option -> value", path)
        spec = NodeSpec(
            name=str(entry.get("name", entry["node"])),
            node=str(entry["node"]),
            args=dict(entry.get("args") or {}),
            max_restarts=int(entry.get("max_restarts", 2)),
            host=None if entry.get("host") is None else str(entry["host"]),
            access=entry.get("access"),
        )
        if hosts.hosts and spec.host not in hosts.hosts:
            raise InputError(f"{where} ({spec.name}): 'host' must be one of {', '.join(hosts.hosts)}", path)
        if not hosts.hosts and spec.host is not None:
            raise InputError(f"{where} ({spec.name}): 'host' needs the launch file's 'hosts'", path)
        try:
            specs = replicate(spec, entry.get("replicas"), entry.get("shards"), where)
        except ValueError as exc:
            raise InputError(str(exc), path) from None
        if "replicas" in entry:
            replicated[spec.name] = [s.name for s in specs]
        nodes += specs
    if node_settings is not None:
        expand_replica_names(nodes, replicated, node_settings)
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
                config = settings.from_mapping(
                    node_settings(spec.node), spec.args, f"nodes[{i}] (name {spec.name}, node {spec.node}) args"
                )
            except ValueError as exc:
                raise InputError(str(exc), path) from None
            if hosts.secure and spec.access is None:
                access = roles.access_of(spec.node, replace(config, name=spec.name))
                spec.access = None if access is None else {k: list(v) for k, v in asdict(access).items() if v}
        if hosts.secure and (spec.access is not None or spec.node.endswith(".py")):
            where = f"nodes[{i}] ({spec.name}).access"
            if spec.access is None:
                raise InputError(f"{where}: under 'security' a program node must list its keys (roles.Access)", path)
            try:
                roles.Access.from_mapping(spec.access, where)
            except ValueError as exc:
                raise InputError(str(exc), path) from None
    return LaunchConfig(
        nodes=nodes,
        endpoint=str(raw.get("endpoint", bus.DEFAULT_ENDPOINT)),
        log_dir=raw.get("log_dir"),
        shutdown_timeout_s=float(raw.get("shutdown_timeout_s", 5.0)),
        stall_timeout_s=float(raw.get("stall_timeout_s", 120.0)),
        hosts=hosts,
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


HOST_KEYS = {"hosts", "port", "lease_s", "security"}  # pipeline/hosts.py
REPLICA_KEYS = {"replicas", "shards"}


def replicate(spec: NodeSpec, replicas, shards, where: str) -> list[NodeSpec]:
    """A node entry with `replicas: N` and `shards: [S0, ..., S(N-1)]` is N nodes `<name>_<i>`,
    replica i with `streams: Si` (its key-expression chunks, e.g. "0000,0002" or "*"): trackers
    that split the streams of a run. Without `replicas`, the node itself."""
    if replicas is None and shards is None:
        return [spec]
    if not isinstance(replicas, int) or isinstance(replicas, bool) or replicas < 1:
        raise ValueError(f"{where} ({spec.name}): 'replicas' must be a positive integer")
    if not isinstance(shards, list) or len(shards) != replicas or not all(isinstance(s, (str, list)) for s in shards):
        raise ValueError(
            f"{where} ({spec.name}): 'shards' must list the streams of each of the {replicas} replica(s) "
            '(key-expression chunks, e.g. "0000,0002")'
        )
    if "streams" in spec.args:
        raise ValueError(f"{where} ({spec.name}): a replicated node's 'streams' come from 'shards', not args")
    return [
        replace(
            spec,
            name=f"{spec.name}_{i}",
            args={**spec.args, "streams": ",".join(map(str, s)) if isinstance(s, list) else s},
        )
        for i, s in enumerate(shards)
    ]


def expand_replica_names(
    nodes: list[NodeSpec], replicas: dict[str, list[str]], node_settings: Callable[[str], type]
) -> None:
    """In settings that list node names (`node_list`: wait_for, tracks_from, until_gone), the name
    of a replicated node stands for all its replicas (`replicas`: name -> their names)."""
    for spec in nodes:
        if spec.node.endswith(".py"):
            continue
        for key, default in settings.node_list_keys(node_settings(spec.node)).items():
            listed = roles.names(spec.args.get(key, default) or "")
            if any(name in replicas for name in listed):
                spec.args[key] = ",".join(n for name in listed for n in replicas.get(name, [name]))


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
    def __init__(self, config: LaunchConfig, hub=None, echo: bool = True, host: str | None = None):
        """`host`: with the launch file's `hosts`, the host to run (its router and nodes)."""
        if config.hosts.hosts and host not in config.hosts.hosts:
            raise InputError(f"this launch file runs on hosts {', '.join(config.hosts.hosts)}: say which (--host NAME)")
        self.config = config
        self.host = host
        if host is not None:
            self.endpoint = config.hosts.endpoint(host)
        else:
            self.endpoint = bus.free_endpoint() if config.endpoint == "auto" else config.endpoint
        self.node_endpoint = self.endpoint  # what its nodes connect to (open_hub: a Unix socket beside it)
        self.hub = hub
        self.echo = echo
        self.children = {spec.name: ChildState(spec) for spec in config.nodes_of(host)}
        self.host_watch: HostWatch | None = None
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
        if self.host is not None:  # its router's TLS and lease settings
            env[bus.BUS_CONFIG_ENV] = json.dumps(self.config.hosts.client_settings(child.spec.name))
        child.process = subprocess.Popen(
            child.spec.command(self.node_endpoint),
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
            self.emit(name, line.rstrip("\n"))

    def emit(self, name: str, line: str) -> None:
        """One output line of `name` (a node, the launcher, or a program run beside them): printed with
        its prefix and appended to <log_dir>/<name>.log. A log that cannot be written (a full disk)
        is given up, said once, and remembered in `log_errors`: the pump goes on reading, so the
        node never blocks on a full pipe."""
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
        self.emit("launcher", text)

    def open_hub(self):
        """This launch's router: on loopback, with a Unix socket beside it for its own nodes
        (`bus.open_hub_for_local_nodes`), or (with `hosts`) this host's, connected to the others."""
        if self.host is None:
            hub, self.node_endpoint = bus.open_hub_for_local_nodes(self.endpoint)
            return hub
        missing = [n.name for n in self.config.nodes_of(self.host) if n.access is None and self.config.hosts.secure]
        if missing:  # the launch file was loaded without the nodes' settings, which give their keys
            raise InputError(f"no keys known for the access control of {', '.join(missing)}")
        clients = {
            n.name: roles.Access.from_mapping(n.access, n.name) for n in self.config.nodes_of(self.host) if n.access
        }
        return bus.open_hub(self.endpoint, self.config.hosts.router_settings(self.host, clients))

    # -- running ---------------------------------------------------------------------------
    def run(self) -> int:
        """Start everything and supervise until the end; return the exit code."""
        from pipeline.state_store import StateStore

        own_hub = self.hub is None
        if own_hub:
            self.hub = self.open_hub()
        local = f" (its nodes on {self.node_endpoint})" if self.node_endpoint != self.endpoint else ""
        self._event(f"hub listening on {self.endpoint}{local}")
        store = StateStore(self.hub)
        self._progress = ProgressWatch(self.hub)
        if self.host is not None:
            self.host_watch = HostWatch(self.hub, self.host, list(self.config.hosts.hosts), self._event)
        try:
            for child in self.children.values():
                self._start(child)
            if self.on_start is not None:
                threading.Thread(target=self.on_start, daemon=True).start()
            bus.freeze_heap()  # the hub session's callbacks (collector, store) run in this process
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
            if self.host_watch is not None:
                self.host_watch.close()
                if self.host_watch.lost:
                    self._event(f"hosts lost during the run: {', '.join(self.host_watch.lost)}")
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
            bus.batch_transmit_threads()  # the hub's starts with its first link (bus: "Transmit threads")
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
