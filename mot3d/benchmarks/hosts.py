"""Three hosts in network namespaces, with mutual TLS and the generated access control (needs root).

`mot3d bench hosts --data DIR --seqs A,B --out OUT` makes three network namespaces as the hosts of
launch/three_hosts.yaml (lidar 10.231.0.1: detector_replay; perception 10.231.0.2: tracker;
logging 10.231.0.3: evaluator + recorder; mot3d/netns.py), makes a development CA and the
certificates, and runs `mot3d launch launch/three_hosts.yaml --host NAME` in each (paths and
sequences overridden). The logging host collects OUT/data_0/ and OUT/metrics.json, compared byte
for byte with the single-host `mot3d run` of the same sequences (OUT/single_host/). Meanwhile it
tries (a) a client without a certificate, and plain TCP, and (b) a client with the tracker's valid
certificate publishing detections: the tracker's received count and the tracks must not change.
Then (c) the perception host is frozen (SIGSTOP of everything in its namespace: a host that
vanished without closing its connections) and a monitor on the logging host must show the tracker
dead within the lease. One line per check; the namespaces are removed even on failure.
Timing: the wall time and the latency (tracks received on the logging host minus the detections'
stamp) of the three-host run against the single-host run, at the same replay rate.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
LAUNCH_FILE = REPO / "launch" / "three_hosts.yaml"
HOSTS = ("lidar", "perception", "logging")


def add_arguments(parser) -> None:
    parser.add_argument("--data", default=None, help="KITTI-layout dataset (default: ../shared/kitti)")
    parser.add_argument("--seqs", default="0003,0017", help="comma-separated sequences (default: 0003,0017)")
    parser.add_argument("--out", required=True, help="output folder (data_0/, metrics.json, single_host/, hosts/)")
    parser.add_argument("--rate", type=float, default=20.0, help="replay rate in frames/s (default: 20)")
    parser.add_argument("--lease", type=float, default=2.0, help="link lease in s (default: 2)")


@dataclass
class Check:
    name: str
    ok: bool
    detail: str

    def line(self) -> str:
        return f"{'PASS' if self.ok else 'FAIL'}  {self.name}: {self.detail}"


@dataclass
class HostsRun:
    checks: list[Check] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)

    def check(self, name: str, ok: bool, detail: str, echo=None) -> None:
        self.checks.append(Check(name, bool(ok), detail))
        if echo is not None:
            echo(self.checks[-1].line())

    @property
    def ok(self) -> bool:
        return bool(self.checks) and all(c.ok for c in self.checks)


def launch_file(workdir: Path, data: str, seqs: list[str], rate: float, lease: float, liveness: bool = False) -> Path:
    """launch/three_hosts.yaml with this run's data, sequences, rate, lease and folders; for the
    liveness phase only a tracker (perception) and an evaluator (logging), waiting for streams."""
    import yaml

    raw = yaml.safe_load(LAUNCH_FILE.read_text())
    raw.update(params={"data": str(Path(data).resolve()), "run": str(workdir)}, lease_s=lease)
    for node in raw["nodes"]:
        if node["node"] == "detector_replay":
            node["args"].update(seqs=",".join(seqs), rate=rate)
    if liveness:
        raw["nodes"] = [n for n in raw["nodes"] if n["node"] in ("tracker", "evaluator")]
        raw["log_dir"] = "${run}/logs-liveness"
    path = workdir / ("liveness.yaml" if liveness else "launch.yaml")
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path


def run_hosts(data: str, seqs: list[str], out: Path, rate: float = 20.0, lease: float = 2.0, echo=print) -> HostsRun:
    from mot3d.certs import make_certificates
    from mot3d.commands.run import run_and_write
    from mot3d.dataset_run import RunOptions
    from mot3d.netns import Namespaces
    from mot3d.node_settings import settings_of
    from pipeline.launcher import load_launch_file
    from pipeline.roles import MONITOR

    result = HostsRun()
    out.mkdir(parents=True, exist_ok=True)
    work = out / "hosts"
    work.mkdir(exist_ok=True)
    single = out / "single_host"
    options = RunOptions.for_dataset(data, seqs, rate=rate, log_dir=str(single / "logs"))
    started = time.monotonic()
    single_run, _ = run_and_write(options, single, echo=False)
    result.timings["single_host_s"] = time.monotonic() - started
    result.timings.update(_latency("single_host", single_run.collector))
    result.check("single-host mot3d run", single_run.exit_code == 0, f"exit code {single_run.exit_code}", echo)

    path = launch_file(work, data, seqs, rate, lease)
    config = load_launch_file(path, settings_of)
    certs = work / "certs"
    make_certificates(certs, config.hosts.hosts, [n.name for n in config.nodes] + [MONITOR])
    with Namespaces(list(HOSTS)) as ns:
        if ns.addresses != config.hosts.hosts:
            raise RuntimeError(f"namespace addresses {ns.addresses} differ from {LAUNCH_FILE}: {config.hosts.hosts}")
        python = [sys.executable, "-m"]
        launchers = {}
        started = time.monotonic()
        for host in ("logging", "perception", "lidar"):  # any order works; the consumers first
            extra = ["--out", str(out)] if host == "logging" else []
            launchers[host] = _start(
                ns, host, [*python, "mot3d.cli", "launch", str(path), "--host", host, *extra], work
            )
        endpoint = config.hosts.endpoint("perception")
        probe = _probe(ns, "lidar", ["no-cert", endpoint, str(certs / "ca.pem")])
        result.check(
            "client without a certificate",
            probe.get("tls_without_certificate", "").startswith("refused"),
            f"TLS: {probe.get('tls_without_certificate')}; plain TCP: {probe.get('plain_tcp')}"
            f" (the router listened after {probe.get('router_listening_after_s')} s)",
            echo,
        )
        injected = _probe(ns, "perception", ["inject", endpoint, str(certs), "tracker", seqs[0], "20"])
        codes = {host: _wait(process, 300) for host, process in launchers.items()}
        result.timings["three_hosts_s"] = time.monotonic() - started
        result.check("three-host launch", all(c == 0 for c in codes.values()), f"exit codes {codes}", echo)
        _compare(result, single, out, seqs, echo)
        _compare_offline(result, data, seqs, out, work / "offline", echo)
        frames = _frames(data, seqs)
        received = _tracker_received(out / "health.json")
        result.check(
            "tracker certificate cannot inject detections",
            injected.get("connected") and injected.get("published") == 20 and received == frames,
            f"probe {injected}; the tracker received {received} detections messages for {frames} frames",
            echo,
        )
        result.timings.update(_latency("three_hosts", None, out / "run.json"))
        _liveness(result, ns, work, data, seqs, rate, lease, echo)
    return result


def _start(ns, host: str, argv: list[str], work: Path, log_name: str | None = None) -> subprocess.Popen:
    log = open(work / f"{log_name or host}.out", "w")
    return subprocess.Popen(ns.command(host, argv), cwd=REPO, stdout=log, stderr=subprocess.STDOUT, text=True)


def _probe(ns, host: str, args: list[str], timeout: float = 90) -> dict:
    argv = ns.command(host, [sys.executable, "-m", "mot3d.benchmarks.host_probes", *args])
    done = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=timeout)
    lines = [line for line in done.stdout.splitlines() if line.startswith("{")]
    return json.loads(lines[-1]) if lines else {"error": (done.stderr or done.stdout).strip()[-300:]}


def _wait(process: subprocess.Popen, timeout: float) -> int | None:
    try:
        return process.wait(timeout)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()
        return None


def _compare(result: HostsRun, single: Path, out: Path, seqs: list[str], echo) -> None:
    same = [s for s in seqs if _read(single / "data_0" / f"{s}.txt") == _read(out / "data_0" / f"{s}.txt")]
    result.check("tracks equal the single-host run", same == seqs, f"{len(same)} of {len(seqs)} sequences", echo)
    metrics = _read(out / "metrics.json")
    result.check(
        "final metrics equal the single-host run",
        metrics is not None and metrics == _read(single / "metrics.json"),
        "metrics.json identical" if metrics else "no metrics.json",
        echo,
    )


def _compare_offline(result: HostsRun, data: str, seqs: list[str], out: Path, offline: Path, echo) -> None:
    """OUT/data_0 and OUT/metrics.json against `mot3d track` and `mot3d eval` run offline (ego none)."""
    import contextlib
    import io

    from mot3d.cli import main as mot3d
    from nodes.evaluator.offline import evaluate_kitti
    from nodes.evaluator.report import json_ready

    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        code = mot3d(["track", "--data", data, "--seqs", ",".join(seqs), "--out", str(offline)])
    same = [s for s in seqs if _read(offline / "data_0" / f"{s}.txt") == _read(out / "data_0" / f"{s}.txt")]
    metrics = None
    if (out / "metrics.json").is_file():
        from nodes.evaluator.config import EvalConfig

        categories = ("car", "pedestrian", "cyclist")
        evaluation = evaluate_kitti(data, offline / "data_0", seqs, categories, EvalConfig.from_mode("default"))
        written = json.loads((out / "metrics.json").read_text())
        written.pop("verdict", None)  # mot3d run's account of the run, beside the classes
        metrics = json.loads(json.dumps(json_ready(evaluation))) == written
    result.check(
        "equal offline mot3d track / mot3d eval",
        code == 0 and same == seqs and metrics,
        f"tracks {len(same)} of {len(seqs)} sequences, metrics {'equal' if metrics else 'DIFFER'}",
        echo,
    )


def _read(path: Path) -> str | None:
    return path.read_text() if path.is_file() else None


def _frames(data: str, seqs: list[str]) -> int:
    from pipeline.formats.dataset import KittiLayout

    layout = KittiLayout(data)
    counts = layout.frame_counts()
    return sum(counts.get(s) or layout.count_frames(s) for s in seqs)


def _tracker_received(health_file: Path) -> int | None:
    if not health_file.is_file():
        return None
    health = [h for h in json.loads(health_file.read_text()) if h["node"] == "tracker"]
    return health[-1]["received"].get("mot3d.detections", 0) if health else None


def _latency(label: str, collector, run_json: Path | None = None) -> dict[str, float]:
    """p50 / p99 of tracks receive time minus stamp, in ms (from a collector or the run.json of a launch --out)."""
    if collector is not None:
        latency = collector.tracks_latency_ms()
    elif run_json is not None and run_json.is_file():
        latency = json.loads(run_json.read_text()).get("tracks_latency_ms", {})
    else:
        latency = {}
    return {f"{label}_{k}_ms": v for k, v in latency.items() if k in ("p50", "p99")}


def _liveness(result: HostsRun, ns, work: Path, data: str, seqs: list[str], rate: float, lease: float, echo) -> None:
    """Freeze the perception host; the monitor on the logging host must show the tracker dead within the lease."""
    from mot3d.netns import signal_namespace
    from mot3d.node_settings import settings_of
    from pipeline.launcher import load_launch_file

    path = launch_file(work, data, seqs, rate, lease, liveness=True)
    config = load_launch_file(path, settings_of)
    launchers = {
        h: _start(ns, h, [sys.executable, "-m", "mot3d.cli", "launch", str(path), "--host", h], work, f"{h}-liveness")
        for h in ("logging", "perception")
    }
    watch_argv = [
        sys.executable,
        "-m",
        "mot3d.benchmarks.host_probes",
        "watch",
        config.hosts.endpoint("logging"),
        str(work / "certs"),
        "120",
    ]
    watcher = subprocess.Popen(ns.command("logging", watch_argv), cwd=REPO, stdout=subprocess.PIPE, text=True)
    try:
        alive_at = _watch_until(watcher, lambda event: {"tracker", "evaluator"} <= set(event["alive"]), 90)
        if alive_at is None:
            result.check("frozen host shown dead within the lease", False, "the tracker never showed alive", echo)
            return
        health_at = _watch_until(watcher, lambda event: {"tracker", "evaluator"} <= set(event["health"]), 3)
        result.check(
            "the monitor sees health across hosts through the access control",
            health_at is not None,
            "tracker (perception) and evaluator (logging) health shown on the logging host"
            if health_at
            else "no health",
            echo,
        )
        time.sleep(0.5)
        frozen = time.time()
        signal_namespace(ns.names["perception"], signal.SIGSTOP)
        dead_at = _watch_until(watcher, lambda event: "tracker" not in event["alive"], lease + 10)
        took = None if dead_at is None else dead_at - frozen
        result.timings["dead_after_s"] = -1.0 if took is None else took
        result.check(
            "frozen host shown dead within the lease",
            took is not None and took <= lease + 1.0,
            f"tracker shown dead {took:.2f} s after its host froze (lease {lease:.1f} s)"
            if took
            else "never shown dead",
            echo,
        )
        signal_namespace(ns.names["perception"], signal.SIGKILL)
        launchers["logging"].send_signal(signal.SIGINT)
        _wait(launchers["logging"], 30)
        summary = (work / "logging-liveness.out").read_text()
        result.check(
            "the run's summary names the lost host",
            "hosts lost during the run: perception" in summary,
            next((line for line in summary.splitlines() if "hosts lost" in line), "no 'hosts lost' line"),
            echo,
        )
    finally:
        watcher.kill()
        for process in launchers.values():
            if process.poll() is None:
                process.kill()
                process.wait()


def _watch_until(watcher: subprocess.Popen, condition, timeout: float) -> float | None:
    """Unix time of the first watch line that meets `condition` (None after `timeout`)."""
    import selectors

    last = getattr(watcher, "last_event", None)  # the state it showed last may already meet it
    if last is not None and condition(last):
        return time.time()
    selector = selectors.DefaultSelector()
    selector.register(watcher.stdout, selectors.EVENT_READ)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if not selector.select(timeout=0.2):
            continue
        line = watcher.stdout.readline()
        if not line:
            return None
        event = json.loads(line)
        watcher.last_event = event if "alive" in event else None
        if "alive" in event and condition(event):
            return event["t"]
    return None


def run(args) -> int:
    from mot3d.netns import have_root
    from pipeline.formats.dataset import KittiLayout

    usable, why = have_root()
    if not usable:
        print(f"mot3d bench hosts: skipped: {why}")
        return 0
    data = args.data or str(REPO.parent / "shared" / "kitti")
    seqs = KittiLayout(data).resolve_sequences(args.seqs)
    result = run_hosts(data, seqs, Path(args.out), rate=args.rate, lease=args.lease)
    t = result.timings
    if "single_host_s" in t and "three_hosts_s" in t:
        print(
            f"wall time: single host {t['single_host_s']:.1f} s, three hosts {t['three_hosts_s']:.1f} s "
            f"(ratio {t['three_hosts_s'] / t['single_host_s']:.2f}; both include start-up; replay at {args.rate:g} frames/s)"
        )
    for label in ("single_host", "three_hosts"):
        if f"{label}_p50_ms" in t:
            print(
                f"latency {label.replace('_', ' ')}: p50 {t[f'{label}_p50_ms']:.2f} ms, p99 {t[f'{label}_p99_ms']:.2f} ms"
            )
    print(f"mot3d bench hosts: {sum(c.ok for c in result.checks)} of {len(result.checks)} checks passed -> {args.out}")
    return 0 if result.ok else 1
