"""Late joiners: a monitor started in the middle of a run shows the current metrics, health and
liveliness within a second, from the publishers' caches (metrics are published only every 4 s
here, so without them it would wait for the next)."""

from __future__ import annotations

import time

import pytest

from mot3d.commands.monitor import BusFeed
from mot3d.dataset_run import RunOptions, run_dataset
from mot3d.monitor_view import MonitorState
from pipeline import bus


@pytest.mark.pipeline
def test_a_monitor_started_mid_run_shows_current_metrics_within_a_second(kitti_root):
    seen = {}

    def join_late(launcher, collector):
        session = bus.open_client(launcher.endpoint)
        try:
            deadline = time.monotonic() + 60
            while not any(m.frames_evaluated for m in collector.metrics()):  # the run has published metrics
                assert time.monotonic() < deadline, "no metrics within 60 s"
                time.sleep(0.1)
            time.sleep(0.5)  # mid-way between two metrics messages
            published = len(collector.metrics())
            state = MonitorState()
            started = time.monotonic()
            feed = BusFeed(session, None)
            while not state.has_snapshot() and time.monotonic() - started < 5:
                feed.pump(state, 0.05)
            seen["after_s"] = time.monotonic() - started
            seen["new_metrics_meanwhile"] = len(collector.metrics()) - published
            seen["snapshot"] = state.snapshot()
            feed.close()
        finally:
            session.close()

    options = RunOptions.for_dataset(str(kitti_root), ["0000", "0003"], rate=25, metrics_period=4.0)
    result = run_dataset(options, echo=False, on_start=join_late)
    assert result.exit_code == 0
    assert seen["after_s"] < 1.0, seen
    assert seen["new_metrics_meanwhile"] == 0  # what it shows came from the cache, not a new message
    snap = seen["snapshot"]
    assert (snap.streams["0000"].frames_evaluated or 0) > 0
    assert {"detector_replay", "tracker", "evaluator"} <= {n for n, s in snap.nodes.items() if s.alive}
    assert all(s.pid for s in snap.nodes.values() if s.alive)  # health of every live node
