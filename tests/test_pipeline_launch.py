"""The launcher: launch-file checks, `mot3d launch` with prefixed logs, restart limit and exit
codes, Ctrl-C; and the pipeline with ego-motion compensation (reference mode) over the bus."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
import yaml

from mot3d.cli import main as mot3d
from mot3d.dataset_run import RunOptions, run_dataset, tracks_text
from mot3d.node_settings import settings_of
from pipeline.errors import InputError
from pipeline.launcher import load_launch_file

REPO = Path(__file__).resolve().parents[1]


def write(tmp_path: Path, config) -> Path:
    path = tmp_path / "launch.yaml"
    path.write_text(config if isinstance(config, str) else yaml.safe_dump(config))
    return path


def test_the_example_launch_files_are_valid_and_take_the_data_folder_as_a_parameter(tmp_path):
    paths = sorted((REPO / "launch").glob("*.yaml"))
    files = {path.name: load_launch_file(path, settings_of, {"data": "/data/kitti"}) for path in paths}
    for name in ("kitti_train.yaml", "kitti_ego_orbslam3.yaml"):
        assert [n.node for n in files[name].nodes] == ["evaluator", "tracker", "detector_replay"]
        assert files[name].nodes[2].args["data"] == "/data/kitti" and files[name].out == f"runs/{name[:-5]}"
    assert files["kitti_ego_orbslam3.yaml"].nodes[1].args["ego"] == "orbslam3"
    for path in paths:  # the data folder has no default: it is wherever the data is on this machine
        with pytest.raises(InputError, match="parameter 'data' has no value: pass --param data=VALUE"):
            load_launch_file(path)
    other = load_launch_file(REPO / "launch" / "swap.yaml", settings_of, {"data": "d", "out": str(tmp_path)})
    assert other.log_dir == f"{tmp_path}/logs" and other.nodes[0].args["out"] == f"{tmp_path}/recording.mcap"
    three = load_launch_file(REPO / "launch" / "three_hosts.yaml", settings_of, {"data": "/data/kitti"})
    assert three.hosts.hosts == {"lidar": "10.231.0.1", "perception": "10.231.0.2", "logging": "10.231.0.3"}
    assert {n.name: n.host for n in three.nodes} == {
        "recorder": "logging",
        "evaluator": "logging",
        "tracker": "perception",
        "detector_replay": "lidar",
    }
    tracker = next(n for n in three.nodes if n.name == "tracker")
    assert "mot/*/detections/*" in tracker.access["subscribes"] and "mot/*/tracks" in tracker.access["publishes"]
    assert not any("detections" in key for key in tracker.access["publishes"])


@pytest.mark.parametrize(
    "config, message",
    [
        ({"nodes": [{"node": "tracker", "colour": 1}]}, "unknown key(s) colour in nodes[0]"),
        ({"nodes": [{"node": "teleporter"}]}, "unknown node type(s) teleporter"),
        ({"nodes": [{"node": "tracker"}, {"node": "tracker"}]}, "node names must be unique: tracker"),
        ({"nodes": []}, "'nodes' must be a non-empty list"),
        ({"hub": "x", "nodes": [{"node": "tracker"}]}, "unknown key(s) hub in launch file"),
        (
            {"nodes": [{"node": "tracker", "args": {"detector": "${det}"}}]},
            "nodes[0].args.detector: unknown parameter ${det}",
        ),
        ({"params": ["data"], "nodes": [{"node": "tracker"}]}, "'params' must map parameter names"),
        ("nodes: [\n  - {node: tracker\n", "not valid YAML"),
    ],
)
def test_bad_launch_files_name_the_problem(tmp_path, config, message):
    path = write(tmp_path, config)
    with pytest.raises(InputError) as err:
        load_launch_file(path)
    assert message in str(err.value) and str(path) in str(err.value)


@pytest.mark.parametrize(
    "args, message",
    [
        (
            {"colour": "red"},
            "nodes[0] (name tracker, node tracker) args: unknown key 'colour' (allowed: trace, detector, categories",
        ),
        ({"mode": "fancy"}, "nodes[0] (name tracker, node tracker) args.mode: must be one of default, reference"),
        ({"name": "other"}, "'name' is set by the launcher"),
    ],
)
def test_a_nodes_args_are_checked_against_its_settings(tmp_path, args, message):
    path = write(tmp_path, {"nodes": [{"node": "tracker", "args": args}]})
    with pytest.raises(InputError) as err:
        load_launch_file(path, settings_of)
    assert message in str(err.value) and str(path) in str(err.value)


def test_mot3d_launch_rejects_an_unknown_node_key_before_starting_anything(tmp_path, capsys):
    path = write(tmp_path, {"nodes": [{"node": "ego_motion", "args": {"voxel_size": 1.2, "voxel": 3}}]})
    assert mot3d(["launch", str(path)]) == 2
    assert f"{path}: nodes[0] (name ego_motion, node ego_motion) args: unknown key 'voxel'" in capsys.readouterr().err


def launch(tmp_path: Path, config: dict, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "mot3d.cli", "launch", str(write(tmp_path, config)), *args],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )


@pytest.mark.pipeline
def test_launch_runs_the_nodes_with_prefixed_logs_and_writes_the_outputs_of_a_run(kitti_root, tmp_path):
    config = {
        "params": {"data": None, "out": str(tmp_path / "run")},
        "endpoint": "auto",
        "log_dir": "${out}/logs",
        "out": "${out}",
        "nodes": [
            {"name": "evaluator", "node": "evaluator", "args": {"period": 0.2}},
            {"name": "tracker", "node": "tracker"},
            {
                "name": "detector_replay",
                "node": "detector_replay",
                "max_restarts": 0,
                "args": {"data": "${data}", "seqs": "0017", "wait_for": "tracker,evaluator"},
            },
        ],
    }
    proc = launch(tmp_path, config, "--param", f"data={kitti_root}")
    out, _ = proc.communicate(timeout=90)
    assert proc.returncode == 0, out
    assert "[evaluator] " in out and "final metrics published: 1 stream(s), 145 frames, 0 without tracks" in out
    assert "[tracker] " in out and "[detector_replay] " in out
    assert "[launcher] evaluator finished" in out
    # its nodes reach the hub over a Unix socket beside its TCP endpoint (bus.local_endpoint)
    hub = re.search(r"\[launcher\] hub listening on tcp/127\.0\.0\.1:(\d+) \(its nodes on (\S+)\)", out)
    assert hub and hub[2] == f"unixsock-stream/{tempfile.gettempdir()}/mot3d-hub-{proc.pid}-{hub[1]}.sock", out
    assert not Path(hub[2].removeprefix("unixsock-stream")).exists()  # gone with the hub
    run = tmp_path / "run"
    assert "published sequence 0017: 145 frames" in (run / "logs" / "detector_replay.log").read_text()
    assert f"mot3d launch: 145 tracks messages over 1 sequence(s) -> {run / 'data_0'}; final metrics: yes" in out
    assert mot3d(["track", "--data", str(kitti_root), "--seqs", "0017", "--out", str(tmp_path / "offline")]) == 0
    assert (run / "data_0" / "0017.txt").read_text() == (tmp_path / "offline" / "data_0" / "0017.txt").read_text()
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics.pop("verdict") == {"complete": True, "problems": []}
    assert set(metrics) == {"car", "pedestrian", "cyclist"}
    assert json.loads((run / "run.json").read_text())["frames_evaluated"] == {"0017": 145}


@pytest.mark.pipeline
def test_a_node_that_keeps_failing_is_restarted_up_to_its_limit_then_the_launch_fails(tmp_path):
    config = {
        "endpoint": "auto",
        "nodes": [
            {"name": "tracker", "node": "tracker"},
            {
                "name": "broken",
                "node": "detector_replay",
                "max_restarts": 1,
                "args": {"data": str(tmp_path / "missing")},
            },
        ],
    }
    proc = launch(tmp_path, config)
    out, _ = proc.communicate(timeout=90)
    assert proc.returncode == 1, out
    assert "[launcher] broken exited with code 2: restarting (1/1)" in out
    assert "[launcher] broken failed with code 2 (restarted 1 time(s)): shutting down" in out
    assert out.count("dataset folder does not exist") == 2
    assert "[tracker] " in out and "interrupted (SIGINT)" in out  # the healthy node was stopped


@pytest.mark.pipeline
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_ctrl_c_or_sigterm_stops_every_node(tmp_path, signum):
    config = {
        "endpoint": "auto",
        "nodes": [{"name": "tracker", "node": "tracker"}, {"name": "evaluator", "node": "evaluator"}],
    }
    proc = launch(tmp_path, config)
    lines = []
    deadline = time.monotonic() + 60
    while sum("INFO" in line for line in lines) < 2 and time.monotonic() < deadline:  # both nodes logged their start
        lines.append(proc.stdout.readline())
    if signum == signal.SIGINT:
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C in a terminal: the whole foreground group
    else:
        proc.send_signal(signal.SIGTERM)  # `timeout`, a container stop: the launcher alone
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 128 + signum, "".join(lines) + out
    assert f"interrupted ({signal.Signals(signum).name}): shutting down" in out
    pids = [int(line.split("pid ")[1].split(")")[0]) for line in lines if "started " in line]
    assert len(pids) == 2
    for pid in pids:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)


@pytest.mark.pipeline
def test_ego_compensated_reference_tracks_over_the_bus_equal_mot3d_track(kitti_root, tmp_path):
    assert (
        mot3d(
            [
                "track",
                "--data",
                str(kitti_root),
                "--seqs",
                "0017",
                "--ego",
                "orbslam3",
                "--mode",
                "reference",
                "--out",
                str(tmp_path / "offline"),
            ]
        )
        == 0
    )
    options = RunOptions.for_dataset(
        data=str(kitti_root), seqs=["0017"], ego="orbslam3", mode="reference", evaluate=False
    )
    result = run_dataset(options, echo=False)
    assert result.exit_code == 0
    frames = {t.header.frame: t for t in result.collector.tracks()}
    assert len(frames) == 145
    assert tracks_text(frames) == (tmp_path / "offline" / "data_0" / "0017.txt").read_text()


def test_mot3d_node_runs_a_node_module(capsys):
    with pytest.raises(SystemExit) as exit_info:
        mot3d(["node", "tracker", "--help"])
    assert exit_info.value.code == 0
    assert "usage: tracker" in capsys.readouterr().out
    assert mot3d(["node", "teleporter"]) == 2
    assert "unknown node 'teleporter' (known: " in capsys.readouterr().err


SIGNAL_WHILE_PARSING = """
import argparse, os, signal, sys
from pipeline import bus
from pipeline.config import NodeSettings

parse_args = argparse.ArgumentParser.parse_args
def parse_after_the_signal(self, *args, **kwargs):  # the launch stopped while this node parsed its options
    os.kill(os.getpid(), getattr(signal, sys.argv[1]))
    return parse_args(self, *args, **kwargs)
argparse.ArgumentParser.parse_args = parse_after_the_signal

def run(config):
    print("ran", flush=True)
    return 0

sys.exit(bus.node_main("parsing", "a node", NodeSettings, run, []))
"""


@pytest.mark.parametrize(
    ("signame", "line", "code"), [("SIGINT", "interrupted (SIGINT)", 130), ("SIGTERM", "stopped (SIGTERM)", 0)]
)
def test_a_node_stopped_while_it_parses_its_options_says_so_without_a_traceback(tmp_path, signame, line, code):
    script = tmp_path / "parsing.py"
    script.write_text(SIGNAL_WHILE_PARSING)
    done = subprocess.run([sys.executable, str(script), signame], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert "Traceback" not in done.stderr, done.stderr
    assert line in done.stdout and "ran" not in done.stdout, done.stdout
    assert done.returncode == code, done.stdout + done.stderr


SWALLOWED_SIGINT = """
import ctypes, os, signal, sys
from pipeline import bus

class Logic(bus.NodeLogic):
    ticks = 0
    receive_timeout = 0.05

    def subscribe(self):
        # a C callback that runs Python code, as llvmlite's does while numba compiles: the
        # KeyboardInterrupt raised in it is reported ("Exception ignored") and dropped
        callback = ctypes.CFUNCTYPE(None)(lambda: os.kill(os.getpid(), signal.SIGINT))
        callback()
        print("subscribed after the swallowed signal", flush=True)

    def tick(self):
        self.ticks += 1

    def done(self):
        return self.ticks > 100  # 5 s of ticks: the signal should end it long before

def run(config):
    node = bus.BusNode("swallowed", config.endpoint, announce=False)
    return bus.run_node(node, Logic())

from pipeline.config import NodeSettings
sys.exit(bus.node_main("swallowed", "a node", NodeSettings, run, ["--endpoint", sys.argv[1]]))
"""


@pytest.mark.pipeline
def test_a_sigint_swallowed_where_it_was_raised_still_stops_the_node_at_its_next_step(tmp_path):
    from pipeline import bus

    endpoint = bus.free_endpoint()
    hub = bus.open_hub(endpoint)
    try:
        script = tmp_path / "swallowed.py"
        script.write_text(SWALLOWED_SIGINT)
        done = subprocess.run(
            [sys.executable, str(script), endpoint], cwd=REPO, capture_output=True, text=True, timeout=60
        )
    finally:
        hub.close()
    assert "Exception ignored" in done.stderr and "KeyboardInterrupt" in done.stderr, done.stderr
    assert "subscribed after the swallowed signal" in done.stdout
    assert "interrupted (SIGINT)" in done.stdout and done.returncode == 130, done.stdout + done.stderr


NESTED_SIGNALS_SCRIPT = """
import os, queue, signal, sys
from pipeline import bus
from pipeline.config import NodeSettings

sent = [0]
def profile(frame, event, arg):  # in the first SIGTERM's handler, not those it lets in: one more at every C call
    handlers, f = 0, frame
    while f is not None:
        handlers += f.f_code.co_name == "_stop_requested"
        f = f.f_back
    if handlers == 1 and event == "c_call" and sent[0] < 50:
        sent[0] += 1
        os.kill(os.getpid(), signal.SIGTERM)

def run(config):
    sys.setprofile(profile)
    print("ready", flush=True)
    inbox = queue.Queue()
    while True:  # as BusNode.receive waits
        try:
            inbox.get(timeout=0.5)
        except queue.Empty:
            pass
code = bus.node_main("nested", "a node", NodeSettings, run, [])
sys.setprofile(None)
print("stopped", code, "after", sent[0], "more signals", flush=True)
os._exit(code)
"""


def wait_until_blocked(pid: int, timeout: float = 5.0) -> None:
    """Until the main thread of `pid` sleeps in the kernel (state S), for at most `timeout` s."""
    deadline = time.monotonic() + timeout
    while Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "S":
        if time.monotonic() > deadline:
            raise TimeoutError(f"process {pid} did not block within {timeout:g} s")
        time.sleep(0.001)


def test_a_sigterm_at_any_point_of_the_sigterm_handler_does_not_hang_the_node():
    """A second SIGTERM is handled inside the first one's handler, wherever that handler is (the
    kernel's on the launcher's death and the launcher watch's come close together): here one more
    comes at every C call the handler makes (with a threading.Event there, the one after it took
    the event's lock waited for that lock for ever). The node stops at once, as for one signal."""
    from pipeline import bus

    proc = subprocess.Popen([sys.executable, "-c", NESTED_SIGNALS_SCRIPT], cwd=REPO, stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        wait_until_blocked(proc.pid)  # in its wait: a signal landing in the profile function would go unprofiled
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=bus.STOP_GRACE_S / 2)  # before the hard exit's backstop
    finally:
        proc.kill()
    stopped = re.search(r"^stopped 0 after (\d+) more signals$", out, re.M)
    assert proc.returncode == 0 and stopped, out
    assert int(stopped.group(1)) >= 1  # the handler did get signals while it ran
