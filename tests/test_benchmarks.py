"""The benchmark commands' own measurements, at a tiny size (the figures are printed by `mot3d bench ...`)."""

import re
import subprocess
import sys
import time

import pytest

from mot3d.benchmarks import echo


@pytest.mark.pipeline
def test_echo_baseline_returns_every_payload_with_its_latency():
    latencies = echo.echo_latency_ms(rate=50.0, frames=20)
    assert len(latencies) == 20
    assert (latencies > 0).all() and (latencies < 10_000).all()


def test_sleep_overshoot_is_measured_per_sleep():
    start = time.perf_counter()
    overshoot = echo.sleep_overshoot_ms(0.2, sleep_s=0.001)
    elapsed_ms = (time.perf_counter() - start) * 1e3
    assert 1 <= len(overshoot) <= 200  # each sleep takes at least 1 ms
    assert (overshoot >= 0).all()
    # the sleeps and their overshoots are most of the time spent (the rest is the loop's own work)
    slept_ms = len(overshoot) * 1.0 + overshoot.sum()
    assert 0.5 * 200.0 <= slept_ms <= elapsed_ms


@pytest.mark.pipeline
def test_bench_record_loses_nothing_with_point_clouds(kitti_root, tmp_path):
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "mot3d.cli",
            "bench",
            "record",
            "--data",
            str(kitti_root),
            "--seqs",
            "0003",
            "--points",
            "100000",
            "--repeats",
            "1",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    # 144 frames: one point cloud and one detections message each
    assert "288 messages" in done.stdout and "messages lost or duplicated per run: 0;" in done.stdout, done.stdout


@pytest.mark.pipeline
def test_bench_pipeline_prints_the_ratio_the_hops_and_the_lidar_path_of_one_run(kitti_root, tmp_path):
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "mot3d.cli",
            "bench",
            "pipeline",
            "--data",
            str(kitti_root),
            "--seqs",
            "0003",
            "--repeats",
            "1",
            "--latency-frames",
            "20",
            "--rate",
            "50",
            "--with-evaluator",
            "--lidar-frames",
            "12",
            "--lidar-out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    out = done.stdout
    assert done.returncode == 0, out + done.stderr
    assert out.startswith("load average ")
    assert re.search(r"pipeline / baseline: p50 \d+\.\dx, p99 \d+\.\dx", out), out
    assert re.search(r"run 1: [\d,]+ frames/s; CPU per frame: detector_replay [\d,]+ us, evaluator", out), out
    for hop in ("tracker: decode", "tracker: tracking", "tracker: put tracks", "ego_motion: KISS-ICP update"):
        assert re.search(rf"{hop}.* +\d+\.\d{{3}} +\d+\.\d{{3}} +\d+\.\d{{2}}\n", out), hop
    assert re.search(r"scan published -> tracks received: p50 [\d.]+ ms.*update: median [\d.]+ ms", out), out
