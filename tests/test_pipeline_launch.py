"""The launcher: launch-file checks, `mot3d launch` with prefixed logs, restart limit and exit
codes, Ctrl-C; and the pipeline with ego-motion compensation (reference mode) over the bus."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from mot3d.cli import main as mot3d
from mot3d.dataset_run import RunOptions, run_dataset, tracks_text
from pipeline.errors import InputError
from pipeline.launcher import load_launch_file

REPO = Path(__file__).resolve().parents[1]


def write(tmp_path: Path, config) -> Path:
    path = tmp_path / "launch.yaml"
    path.write_text(config if isinstance(config, str) else yaml.safe_dump(config))
    return path


def test_the_example_launch_files_are_valid():
    files = {path.name: load_launch_file(path) for path in sorted((REPO / "launch").glob("*.yaml"))}
    for name in ("kitti_train.yaml", "kitti_ego_orbslam3.yaml"):
        assert [n.node for n in files[name].nodes] == ["evaluator", "tracker", "detector_replay"]
    assert files["kitti_ego_orbslam3.yaml"].nodes[1].args["ego"] == "orbslam3"


@pytest.mark.parametrize(
    "config, message",
    [
        ({"nodes": [{"node": "tracker", "colour": 1}]}, "unknown key(s) colour in nodes[0]"),
        ({"nodes": [{"node": "teleporter"}]}, "unknown node type(s) teleporter"),
        ({"nodes": [{"node": "tracker"}, {"node": "tracker"}]}, "node names must be unique: tracker"),
        ({"nodes": []}, "'nodes' must be a non-empty list"),
        ({"hub": "x", "nodes": [{"node": "tracker"}]}, "unknown key(s) hub in launch file"),
        ("nodes: [\n  - {node: tracker\n", "not valid YAML"),
    ],
)
def test_bad_launch_files_name_the_problem(tmp_path, config, message):
    path = write(tmp_path, config)
    with pytest.raises(InputError) as err:
        load_launch_file(path)
    assert message in str(err.value) and str(path) in str(err.value)


def launch(tmp_path: Path, config: dict) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "mot3d.cli", "launch", str(write(tmp_path, config))],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )


@pytest.mark.pipeline
def test_launch_runs_the_nodes_with_prefixed_logs(kitti_root, tmp_path):
    config = {
        "endpoint": "auto",
        "log_dir": str(tmp_path / "logs"),
        "nodes": [
            {"name": "evaluator", "node": "evaluator", "args": {"period": 0.2}},
            {"name": "tracker", "node": "tracker"},
            {
                "name": "detector_replay",
                "node": "detector_replay",
                "max_restarts": 0,
                "args": {"data": str(kitti_root), "seqs": "0017", "wait_for": "tracker,evaluator"},
            },
        ],
    }
    proc = launch(tmp_path, config)
    out, _ = proc.communicate(timeout=90)
    assert proc.returncode == 0, out
    assert "[evaluator] " in out and "final metrics published: 1 stream(s), 145 frames, 0 without tracks" in out
    assert "[tracker] " in out and "[detector_replay] " in out
    assert "[launcher] evaluator finished" in out
    assert "published sequence 0017: 145 frames" in (tmp_path / "logs" / "detector_replay.log").read_text()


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
