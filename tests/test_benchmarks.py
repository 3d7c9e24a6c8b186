"""The benchmark commands' own measurements, at a tiny size (the figures are printed by `mot3d bench ...`)."""

import platform
import re
import subprocess
import sys
import time

import numpy as np
import pytest

from mot3d.benchmarks import echo
from pipeline.formats.dataset import KittiLayout


@pytest.mark.pipeline
def test_echo_baseline_returns_every_payload_with_its_latency():
    latencies = echo.echo_latency_ms(rate=50.0, frames=20)
    assert len(latencies) == 20
    assert (latencies > 0).all() and (latencies < 10_000).all()


class FakeClock:
    """A clock whose sleeps take what they are asked plus a scripted overshoot."""

    def __init__(self, overshoots_s):
        self.now, self.overshoots = 0.0, list(overshoots_s)

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += seconds + self.overshoots.pop(0)


def test_sleep_overshoot_is_measured_per_sleep():
    clock = FakeClock([0.0, 0.002, 0.0005, 0.040])  # the last sleep wakes 40 ms late
    overshoot = echo.sleep_overshoot_ms(0.045, sleep_s=0.001, clock=clock, sleep=clock.sleep)
    np.testing.assert_allclose(overshoot, [0.0, 2.0, 0.5, 40.0], atol=1e-9)
    assert clock.now == pytest.approx(0.0465) and not clock.overshoots  # it stopped once the time was up


@pytest.mark.pipeline
def test_process_cpu_reads_the_cpu_time_between_two_instants():
    from mot3d.benchmarks.streaming import ProcessCpu

    by_hand = ProcessCpu()
    by_hand.samples = [(0, 1.0), (10, 2.0), (20, 2.0)]
    assert by_hand.seconds_between(2, 7) == pytest.approx(0.5)  # linear between samples
    assert by_hand.seconds_between(5, 20) == pytest.approx(0.5)
    assert by_hand.seconds_between(5, 25) is None  # after the last sample: unknown
    with ProcessCpu() as sampler:
        time.sleep(0.05)
        start, cpu0 = time.time_ns(), time.process_time()
        while time.process_time() - cpu0 < 0.3:  # 0.3 s of this process's CPU
            pass
        end = time.time_ns()
        time.sleep(0.05)
    assert sampler.seconds_between(start, end) == pytest.approx(0.3, abs=0.05)


def test_what_bounds_a_flat_out_rate_by_hand():
    from mot3d.benchmarks.streaming import RunCpu, bound_by

    def run(tracker_s, evaluator_s, hub_s):  # 1,000 frames in 1 s on 2 cores
        return RunCpu(1000, 1.0, {"tracker": tracker_s, "evaluator": evaluator_s, "detector_replay": 0.15}, hub_s, 2)

    busy = [run(0.78, 0.71, 0.32), run(0.8, 0.72, 0.33)]  # 1.96 and 2.00 of the 2 cores' 2 s
    assert busy[0].cores_share() == pytest.approx(0.98) and busy[0].busiest() == "tracker"
    assert bound_by(busy, 2500.0) == (
        "the 2 cores, busy 98%-100% of the time, at 1,960-2,000 us of CPU per frame (2,500 frames/s allows 800)"
    )
    assert bound_by(busy).endswith("at 1,960-2,000 us of CPU per frame")  # a target met: no allowance
    one_core = [run(0.97, 0.0, 0.15), run(0.98, 0.0, 0.14)]  # 64% of the cores, the tracker 97-98% of one
    assert bound_by(one_core) == (
        "the tracker's one core, busy 97%-98% of the time: its 970-980 us per frame allow at most 1,020-1,031 frames/s"
    )
    beyond_one_core = [run(1.08, 0.0, 0.07), run(1.09, 0.0, 0.07)]  # its threads together: 108-109% of one core
    assert bound_by(beyond_one_core) == (
        "the tracker, busy 108%-109% of one core's time (its thread that handles the frames flat out, zenoh's "
        "threads beside it): 1,080-1,090 us of CPU per frame"
    )
    assert bound_by([run(0.6, 0.3, 0.2)]) == (
        "neither the cores (62% busy) nor one node's core: the hand-offs between the processes"
    )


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
def test_bench_fleet_measures_each_stream_and_the_largest_n(kitti_root, tmp_path):
    argv = ["bench", "fleet", "--data", str(kitti_root), "--seqs", "0003,0017", "--streams", "2,3"]
    argv += ["--frames", "10", "--rate", "20", "--configs", "1,2", "--target-ms", "10000", "--out", str(tmp_path)]
    done = subprocess.run([sys.executable, "-m", "mot3d.cli", *argv], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    assert done.stdout.count("holds < 10000 ms") == 4, done.stdout  # N = 2, 3 with 1 tracker and with 2 replicas
    assert "largest N with p99 < 10000 ms, 1: 3" in done.stdout and "largest N with p99 < 10000 ms, 2: 3" in done.stdout
    assert sorted(p.name for p in (tmp_path / "data_3" / "label_02").iterdir()) == ["s000.txt", "s001.txt", "s002.txt"]


def test_bench_hosts_without_root_skips_with_a_clear_message(monkeypatch, capsys):
    from mot3d.cli import main as mot3d

    monkeypatch.setattr("os.geteuid", lambda: 1000)
    assert mot3d(["bench", "hosts", "--out", "unused"]) == 0
    assert "mot3d bench hosts: skipped: needs root (network namespaces)" in capsys.readouterr().out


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
    assert re.search(
        rf"interpreter: CPython {re.escape(platform.python_version())} from {re.escape(sys.base_prefix)} ", out
    )
    frames = KittiLayout(kitti_root).count_frames("0003")
    for when in ("", " after the runs"):
        found = re.search(
            rf"host reference{when}: the tracker's frame in this process, hot, no bus \(decode, 3 classes, encode\): "
            rf"median (\d+) us over 0003's {frames} frames \(5 passes: (\d+)-(\d+) us;",
            out,
        )
        assert found, out
        median, low, high = map(int, found.groups())
        assert 0 < low <= median <= high, found.group(0)
    assert re.search(r"pipeline / baseline: p50 \d+\.\dx, p99 \d+\.\dx", out), out
    assert re.search(r"run 1: [\d,]+ frames/s; CPU per frame: detector_replay [\d,]+ us, evaluator", out), out
    assert re.search(
        r"hub \+ collector \(this process\) [\d,]+ us; total [\d,]+ us, \d+% of the \d+ cores' time; \w+ \d+% of a core",
        out,
    ), out
    assert re.search(
        r"what bounds it: (the \d+ cores, busy|the \w+'s one core, busy|the \w+, busy \d+%|neither the cores)", out
    ), out
    for hop in ("tracker: decode", "tracker: tracking", "tracker: put tracks", "ego_motion: KISS-ICP update"):
        assert re.search(rf"{hop}.* +\d+\.\d{{3}} +\d+\.\d{{3}} +\d+\.\d{{2}}\n", out), hop
    assert re.search(r"scan published -> tracks received: p50 [\d.]+ ms.*update: median [\d.]+ ms", out), out


@pytest.mark.pipeline
def test_bench_pipeline_with_no_throughput_runs_measures_the_latency_alone(kitti_root):
    argv = ["bench", "pipeline", "--data", str(kitti_root), "--seqs", "0003", "--repeats", "0"]
    argv += ["--latency-frames", "10", "--rate", "50", "--lidar-frames", "0"]
    done = subprocess.run([sys.executable, "-m", "mot3d.cli", *argv], capture_output=True, text=True, timeout=300)
    out = done.stdout
    assert done.returncode == 0, out + done.stderr
    assert re.search(r"pipeline / baseline: p50 \d+\.\dx, p99 \d+\.\dx", out), out
    assert "frames/s" not in out and "scan published" not in out, out
