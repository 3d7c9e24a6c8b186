"""The demo path (the project's main job) at a reduced size."""
import json
import subprocess
import sys


def test_demo_runs_end_to_end_and_caches_the_scenario(tmp_path):
    out = tmp_path / "demo"
    cmd = [sys.executable, "-m", "pipeline.cli", "demo", "--out", str(out), "--frames", "80"]
    first = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert first.returncode == 0, first.stderr
    assert "mot3d synth" in first.stdout
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics) == {"car", "pedestrian", "cyclist"}
    assert metrics["car"]["sAMOTA"] > 0.5 and metrics["car"]["TP"] > 100
    assert sorted(p.name for p in (out / "tracks" / "data_0").iterdir()) == ["0000.txt"]
    second = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert second.returncode == 0 and "cached" in second.stdout
    assert json.loads((out / "metrics.json").read_text()) == metrics
