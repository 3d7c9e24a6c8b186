"""The run's verdict (mot3d/verdict.py) on hand-made accounts of a run: what is complete, and how
each kind of loss is named, with its streams and frames."""

from __future__ import annotations

import errno
from dataclasses import dataclass, field

import numpy as np

from mot3d.verdict import frame_ranges, judge
from pipeline import codecs


@dataclass
class Child:
    restarts: int = 0
    exit_code: int | None = 0
    spec: object = None


@dataclass
class Launcher:
    """What judge() reads of a pipeline.launcher.Launcher."""

    interrupted: str | None = None
    stalled: str | None = None
    failed: str | None = None
    log_errors: list = field(default_factory=list)
    children: dict = field(default_factory=lambda: {"tracker": Child(), "evaluator": Child()})


def tracks(stream: str, frame: int, seq: int = 0, x: float = 1.0) -> codecs.Tracks:
    header = codecs.Header("mot3d.tracks", 1, stream, frame, 5, seq, "tracker", "ego")
    one = np.array([[x, 0, 0, 4, 2, 1.5, 0]])
    return codecs.Tracks(
        header, np.array([1]), one, np.zeros((1, 3)), np.ones(1), ["Car"], np.ones(1, int), np.zeros(1, int)
    )


def metrics(evaluated: dict, without: dict) -> codecs.Metrics:
    header = codecs.Header("mot3d.metrics", 1, "@all", -1, 5, 0, "evaluator", "none")
    return codecs.Metrics(header, True, "3d", 0.25, evaluated, without, {})


def health(node: str, **extra) -> codecs.Health:
    header = codecs.Header("mot3d.health", 1, "@all", -1, 5, 0, node, "none")
    return codecs.Health(header, node, 1, 0, 1.0, "stopping", {}, {}, {}, {}, {}, dict(extra))


ANNOUNCED = {"0000": 3, "0002": 2}
ALL_TRACKS = [tracks("0000", f) for f in range(3)] + [tracks("0002", f) for f in range(2)]


def test_a_run_with_everything_is_complete():
    verdict = judge(["0000", "0002"], ANNOUNCED, ALL_TRACKS, metrics(ANNOUNCED, {"0000": 0, "0002": 0}), {}, Launcher())
    assert verdict.complete and verdict.problems == []


def test_missing_and_differing_frames_are_named_with_their_streams_and_frames():
    sent = ALL_TRACKS[:1] + [tracks("0000", 0, seq=9)] + [tracks("0002", 1, x=2.0), tracks("0002", 1, seq=3)]
    verdict = judge(
        ["0000", "0002"], ANNOUNCED, sent, metrics({"0000": 3, "0002": 1}, {"0000": 2, "0002": 0}), {}, Launcher()
    )
    assert not verdict.complete
    assert [str(p) for p in verdict.problems] == [
        "frames_not_tracked: stream 0000: 2 of 3 frames (1-2)",
        "frames_not_tracked: stream 0002: 1 of 2 frames (0)",
        "frames_tracked_twice: stream 0002: frames 1 have two different tracks messages",
        "frames_without_tracks: stream 0000: 2 frames evaluated without tracks",
        "frames_not_evaluated: stream 0002: 1 of 2 frames evaluated",
    ]
    assert "1 frame(s) tracked again (identically) after a tracker restart" in verdict.notes


def test_node_accounts_timeouts_gaps_and_the_disk_are_problems():
    launcher = Launcher(interrupted="SIGTERM", log_errors=[("OUT/logs/tracker.log", OSError(errno.ENOSPC, "No space"))])
    final = {
        "tracker": [health("tracker", frames_missed=4, end_timeouts=1)],
        "recorder": [health("recorder", disk_full=1)],
    }
    verdict = judge(["0000"], {"0000": 3}, ALL_TRACKS[:3], None, final, launcher)
    assert verdict.kinds() == {"interrupted", "no_final_metrics", "frames_missed", "timeout", "disk_full"}
    assert any("OUT/logs/tracker.log" in p.detail for p in verdict.problems if p.kind == "disk_full")


def test_a_stream_never_announced_is_a_problem():
    verdict = judge(["0000", "0009"], {"0000": 3}, ALL_TRACKS[:3], metrics({"0000": 3}, {"0000": 0}), {}, Launcher())
    assert [p.kind for p in verdict.problems] == ["stream_not_announced"]


def test_frame_ranges():
    assert frame_ranges([0, 1, 2, 5, 7, 8]) == "0-2, 5, 7-8"
    assert frame_ranges([]) == ""
