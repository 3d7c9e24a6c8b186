"""The live monitor: its state and view, a killed node shown dead within a second over a real
hub, and `mot3d monitor --once` on a live `mot3d run`."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import pytest
from record_support import REPO, Processes, hub, wait_alive
from rich.console import Console

from mot3d.commands.monitor import BusFeed
from mot3d.monitor_view import MonitorState, render
from pipeline import bus, codecs


def header(cls, source: str, stream: str = bus.RUN_STREAM, frame: int = -1, stamp_ns: int = 0) -> codecs.Header:
    return codecs.Header(cls.SCHEMA, 1, stream, frame, stamp_ns, 0, source, "none")


def metrics(frames: int) -> codecs.Metrics:
    car = {
        "sAMOTA": 0.9,
        "AMOTA": 0.4,
        "AMOTP": 0.7,
        "MOTA": 0.85,
        "MOTP": 0.76,
        "IDS": 2,
        "FRAG": 5,
        "FP": 10,
        "FN": 20,
    }
    return codecs.Metrics(
        header(codecs.Metrics, "evaluator"),
        final=False,
        iou="3d",
        threshold=0.25,
        frames_evaluated={"0000": frames},
        frames_without_tracks={"0000": 1},
        classes={"car": car},
    )


def health(node: str, dropped: int = 0) -> codecs.Health:
    return codecs.Health(
        header(codecs.Health, node),
        node=node,
        pid=123,
        restarts=0,
        uptime_s=3.0,
        state="running",
        received={"mot3d.detections": 7},
        published={"mot3d.tracks": 7},
        rejected={"not_msgpack": 1},
        gaps={},
        publisher_resets={},
        extra={"dropped": dropped},
    )


def text_of(renderable) -> str:
    console = Console(record=True, width=200)
    console.print(renderable)
    return console.export_text()


def test_state_snapshot_and_view():
    state = MonitorState()
    state.on_alive("tracker", True)
    state.on_alive("evaluator", True)
    assert not state.has_snapshot()
    state.on_metrics(metrics(0), now=0.0)
    state.on_metrics(metrics(5), "evaluator/noisy", now=0.0)  # a per-source segment: not the stream's total
    state.on_health(health("tracker"), now=0.0)
    state.on_health(health("evaluator", dropped=3), now=0.0)
    assert not state.has_snapshot()  # metrics of no frame yet
    state.on_metrics(metrics(40), now=1.0)
    assert state.has_snapshot()
    for i in range(11):  # tracks at 10 frames/s, 5 ms after their stamp
        state.on_tracks({"stream": "0000", "frame": i, "stamp_ns": i * 10**8}, i * 10**8 + 5_000_000, now=i * 0.1)
    snap = state.snapshot(now=1.0).to_dict()
    assert snap["metrics"]["evaluator"]["classes"]["car"]["MOTA"] == 0.85
    assert set(snap["metrics"]) == {"evaluator", "evaluator/noisy"}
    assert snap["streams"]["0000"]["frames_evaluated"] == 40 and snap["streams"]["0000"]["frames_without_tracks"] == 1
    assert snap["streams"]["0000"]["fps"] == pytest.approx(11.0)
    assert snap["streams"]["0000"]["latency_p50_ms"] == pytest.approx(5.0)
    assert snap["nodes"]["evaluator"] == {
        "alive": True,
        "state": "running",
        "pid": 123,
        "restarts": 0,
        "uptime_s": 3.0,
        "received": 7,
        "published": 7,
        "dropped": 3,
        "rejected": 1,
        "gaps": 0,
        "health_age_s": 1.0,
        "input_missing_s": None,
    }
    state.on_alive("tracker", False)
    text = text_of(render(state.snapshot(now=1.0)))
    assert "85.00" in text and "76.00" in text  # MOTA, MOTP in %
    assert "DEAD" in text and text.count("alive") >= 2


def test_stream_filter():
    state = MonitorState(stream="0003")
    state.on_tracks({"stream": "0000", "frame": 0, "stamp_ns": 0}, 1, now=0.0)
    state.on_tracks({"stream": "0003", "frame": 0, "stamp_ns": 0}, 1, now=0.0)
    state.on_metrics(metrics(40))
    assert list(state.snapshot().streams) == ["0003"]


@pytest.mark.pipeline
def test_a_killed_node_is_shown_dead_within_a_second(tmp_path):
    procs = Processes(tmp_path)
    try:
        with hub() as endpoint:
            session = bus.open_client(endpoint)
            state = MonitorState()
            feed = BusFeed(session, None)
            tracker = procs.node("tracker", "tracker", endpoint)
            wait_alive(endpoint, ["tracker"])
            deadline = time.monotonic() + 10
            while not (state.nodes.get("tracker") and state.nodes["tracker"].alive and state.nodes["tracker"].health):
                assert time.monotonic() < deadline, "the monitor never saw the tracker"
                feed.pump(state, 0.1)
            tracker.send_signal(signal.SIGKILL)
            killed = time.monotonic()
            while state.nodes["tracker"].alive:
                assert time.monotonic() - killed < 1.0, "the monitor still shows the killed tracker alive after 1 s"
                feed.pump(state, 0.05)
            assert "DEAD" in text_of(render(state.snapshot()))
            feed.close()
            session.close()
    finally:
        procs.kill_all()


@pytest.mark.pipeline
def test_monitor_once_prints_the_running_metrics_of_a_live_run(tmp_path, kitti_root):
    endpoint = bus.free_endpoint()
    run = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "mot3d.cli",
            "run",
            "--data",
            str(kitti_root),
            "--seqs",
            "0000,0003",
            "--rate",
            "40",
            "--out",
            str(tmp_path / "run"),
            "--endpoint",
            endpoint,
            "--quiet",
        ],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        out = subprocess.run(
            [
                sys.executable,
                "-m",
                "mot3d.cli",
                "monitor",
                "--once",
                "--json",
                "--endpoint",
                endpoint,
                "--timeout",
                "20",
            ],
            capture_output=True,
            text=True,
            cwd=REPO,
            timeout=60,
        )
        text = subprocess.run(
            [sys.executable, "-m", "mot3d.cli", "monitor", "--once", "--stream", "0000", "--endpoint", endpoint],
            capture_output=True,
            text=True,
            cwd=REPO,
            timeout=60,
        )
        assert run.wait(60) == 0, run.stdout.read()
    finally:
        if run.poll() is None:
            run.kill()
    assert out.returncode == 0, out.stderr
    snap = json.loads(out.stdout)
    (evaluator,) = snap["metrics"].values()
    assert not evaluator["final"]  # running metrics: the run was still going
    assert set(evaluator["classes"]) == {"car", "pedestrian", "cyclist"}
    evaluated = snap["streams"]["0000"]["frames_evaluated"]
    assert 0 < evaluated < 154
    assert snap["streams"]["0000"]["tracks_seen"] > 0 and snap["streams"]["0000"]["latency_p50_ms"] > 0
    assert {"detector_replay", "tracker", "evaluator"} <= {
        n for n, s in snap["nodes"].items() if s["alive"] and s["pid"]
    }
    assert text.returncode == 0, text.stderr
    assert (
        "running metrics" in text.stdout
        and "car" in text.stdout
        and "0000" in text.stdout
        and "0003" not in text.stdout
    )


def test_no_hub_is_an_error_that_names_the_endpoint_without_zenohs_rust_location():
    from mot3d.commands.monitor import connect

    endpoint = bus.free_endpoint()  # nobody listens there
    with pytest.raises(ConnectionError) as error:
        connect(endpoint, timeout=0.0)
    text = str(error.value)
    assert text.startswith(f"no hub at {endpoint} within 0 s (") and "Unable to connect" in text
    assert ".rs:" not in text and ".cargo" not in text
