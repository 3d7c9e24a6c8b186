"""The demo path (the project's main job) at a reduced size: synthetic LiDAR, the whole
multi-process pipeline with KISS-ICP poses, the monitor's lines, the report."""

import json
import subprocess
import sys

import pytest
import yaml

pytestmark = pytest.mark.pipeline
FRAMES = 36


def demo(out, *extra):
    cmd = [sys.executable, "-m", "mot3d.cli", "demo", "--out", str(out), "--frames", str(FRAMES), *extra]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300)


def test_demo_runs_the_pipeline_end_to_end_and_caches_the_scenario(tmp_path):
    out = tmp_path / "demo"
    first = demo(out)
    assert first.returncode == 0, first.stdout + first.stderr
    assert "mot3d synth" in first.stdout and "--lidar" in first.stdout
    assert len(list((out / "data" / "velodyne" / "0000").glob("*.bin"))) == FRAMES
    launch = {n["name"]: n for n in yaml.safe_load((out / "launch.yaml").read_text())["nodes"]}
    assert set(launch) == {"detector_replay", "ego_motion", "tracker", "evaluator", "recorder"}
    assert "[monitor] stream 0000:" in first.stdout  # not a terminal: the monitor's progress lines
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics) == {"car", "pedestrian", "cyclist"}
    assert metrics["car"]["sAMOTA"] > 0.6 and metrics["car"]["TP"] > 100  # measured: 0.69
    for key in ("sAMOTA", "AMOTA", "AMOTP", "MOTA", "MOTP", "IDS", "FRAG"):
        assert key in first.stdout
    assert f"{100 * metrics['car']['sAMOTA']:.2f}" in first.stdout
    assert "absolute trajectory error" in first.stdout and "every pose reliable" in first.stdout
    run = json.loads((out / "run.json").read_text())
    assert run["frames_without_tracks"] == {"0000": 0} and run["gaps"] == {}
    assert (out / "recording.mcap").stat().st_size > FRAMES * 1_000_000  # the point clouds are in it
    assert "mot3d run --data DIR --ego kiss-icp" in first.stdout
    second = demo(out)
    assert second.returncode == 0 and "cached" in second.stdout and "mot3d synth" not in second.stdout
    again = json.loads((out / "metrics.json").read_text())  # KISS-ICP's parallel sums are not bit-reproducible
    assert all(abs(again[c]["sAMOTA"] - metrics[c]["sAMOTA"]) < 0.02 for c in metrics)


def test_demo_on_the_degenerate_corridor_reports_unreliable_poses(tmp_path):
    done = demo(tmp_path / "corridor", "--scene", "corridor")
    assert done.returncode == 0, done.stdout + done.stderr
    assert "poses UNRELIABLE (first at frame" in done.stdout and "The tracker kept running" in done.stdout
    assert "warning [ego_motion]" in done.stdout
    health = {h["node"]: h for h in json.loads((tmp_path / "corridor" / "health.json").read_text())}
    assert health["tracker"]["extra"]["unreliable_poses"] >= FRAMES - 5
    assert "car" in json.loads((tmp_path / "corridor" / "metrics.json").read_text())
