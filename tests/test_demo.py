"""The demo path (the project's main job) at a reduced size: synthetic LiDAR, the whole
multi-process pipeline with KISS-ICP poses, the monitor's lines, the report."""

import json
import subprocess
import sys

import pytest
import yaml

from mot3d.commands.demo import SYNTH_STAMP

pytestmark = pytest.mark.pipeline
FRAMES = 36


def demo(out, *extra):
    cmd = [sys.executable, "-m", "mot3d.cli", "demo", "--out", str(out), "--frames", str(FRAMES), *extra]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300)


def test_demo_runs_the_pipeline_end_to_end_and_caches_the_scenario(tmp_path):
    out = tmp_path / "demo"
    first = demo(out)
    assert first.returncode == 0, first.stdout + first.stderr
    scans = sorted((out / "data" / "velodyne" / "0000").glob("*.bin"))
    assert len(scans) == FRAMES
    launch = {n["name"]: n for n in yaml.safe_load((out / "launch.yaml").read_text())["nodes"]}
    assert set(launch) == {"detector_replay", "ego_motion", "tracker", "evaluator", "recorder"}
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics.pop("verdict") == {"complete": True, "problems": []}
    assert set(metrics) == {"car", "pedestrian", "cyclist"}
    assert metrics["car"]["sAMOTA"] > 0.6 and metrics["car"]["TP"] > 100  # measured: 0.69
    run = json.loads((out / "run.json").read_text())
    assert run["final_metrics"] and run["launcher"]["exit_code"] == 0
    assert run["frames_evaluated"] == {"0000": FRAMES} and run["frames_without_tracks"] == {"0000": 0}
    assert run["gaps"] == {} and run["rejected"] == {}
    health = {h["node"]: h for h in json.loads((out / "health.json").read_text())}
    assert health["ego_motion"]["published"]["mot3d.ego_pose"] == FRAMES
    ego = json.loads((out / "ego_trajectory.json").read_text())
    assert ego["complete"] and ego["poses"] == FRAMES and ego["unreliable_frames"] == []
    assert ego["metrics"]["ate_rmse"] < 0.5  # m
    assert (out / "recording.mcap").stat().st_size > FRAMES * 1_000_000  # the point clouds are in it
    stamp = (out / "data" / SYNTH_STAMP).stat().st_mtime_ns
    mtimes = [p.stat().st_mtime_ns for p in scans]
    second = demo(out)
    assert second.returncode == 0, second.stdout + second.stderr
    assert [p.stat().st_mtime_ns for p in scans] == mtimes  # the scenario was cached, not synthesised again
    assert (out / "data" / SYNTH_STAMP).stat().st_mtime_ns == stamp
    again = json.loads((out / "metrics.json").read_text())  # KISS-ICP's parallel sums are not bit-reproducible
    assert all(abs(again[c]["sAMOTA"] - metrics[c]["sAMOTA"]) < 0.02 for c in metrics)


def test_demo_on_the_degenerate_corridor_reports_unreliable_poses(tmp_path):
    out = tmp_path / "corridor"
    done = demo(out, "--scene", "corridor")
    assert done.returncode == 0, done.stdout + done.stderr
    ego = json.loads((out / "ego_trajectory.json").read_text())
    assert ego["complete"] and len(ego["unreliable_frames"]) >= FRAMES - 5
    health = {h["node"]: h for h in json.loads((out / "health.json").read_text())}
    assert health["tracker"]["extra"]["unreliable_poses"] >= FRAMES - 5
    assert health["ego_motion"]["extra"]["unreliable_poses"] >= FRAMES - 5
    assert json.loads((out / "run.json").read_text())["launcher"]["exit_code"] == 0
    assert "car" in json.loads((out / "metrics.json").read_text())
