"""`mot3d replay`: options, timing, and the regression workflow — a recorded run's detections
replayed into a fresh tracker give byte-identical tracks (real processes over a Zenoh hub)."""

from __future__ import annotations

import argparse
import subprocess
import sys
import time

import pytest
from record_support import REPO, Processes, hub, recorded, recorded_payloads, wait_alive
from test_record import detections

from mot3d.commands.replay import KeyFilter, parse_rate, parse_remap, remapped
from nodes.recorder.mcap_writer import RecordingWriter
from pipeline import codecs
from pipeline.mcap_io import Recording

SEQS = "0000,0003"


def test_options():
    assert parse_rate("max") is None
    assert parse_rate("2.5") == 2.5
    for bad in ("0", "-1", "fast"):
        with pytest.raises(argparse.ArgumentTypeError):
            parse_rate(bad)
    assert parse_remap("mot/0000/detections/a=mot/0000/detections/b/") == (
        "mot/0000/detections/a",
        "mot/0000/detections/b",
    )
    with pytest.raises(argparse.ArgumentTypeError):
        parse_remap("no-equals-sign")
    rules = [("mot/0000/detections/a", "mot/0000/detections/b")]
    assert remapped("mot/0000/detections/a", rules) == "mot/0000/detections/b"
    assert remapped("mot/0000/detections/ab", rules) == "mot/0000/detections/ab"  # whole chunks only
    keys = KeyFilter("mot/*/detections/**,mot/*/eos/detector_replay")
    assert keys("mot/0000/detections/pointrcnn") and keys("mot/0003/eos/detector_replay")
    assert not keys("mot/0000/tracks") and not keys("mot/0000/eos/tracker")
    assert not KeyFilter("mot/**")("mot/@health/tracker")


def write_recording(path, n: int, spacing_ns: int) -> list[bytes]:
    writer = RecordingWriter(path)
    payloads = [codecs.encode(detections("0000", f, seq=f)) for f in range(n)]
    for f, payload in enumerate(payloads):
        writer.write("mot/0000/detections/a", payload, log_time_ns=10**18 + f * spacing_ns)
    writer.close()
    return payloads


@pytest.mark.pipeline
@pytest.mark.parametrize("rate, min_s, max_s", [("2", 0.45, 1.5), ("max", 0.0, 0.3)])
def test_replay_keeps_timing_scaled_and_remaps_keys(tmp_path, rate, min_s, max_s):
    payloads = write_recording(tmp_path / "in.mcap", 21, spacing_ns=50_000_000)  # 1 s of messages
    procs = Processes(tmp_path)
    try:
        with hub() as endpoint:
            procs.node("recorder", "recorder", endpoint, "--out", str(tmp_path / "out.mcap"))
            wait_alive(endpoint, ["recorder"])
            out = subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "mot3d.cli",
                    "replay",
                    str(tmp_path / "in.mcap"),
                    "--rate",
                    rate,
                    "--remap",
                    "mot/0000/detections/a=mot/0000/detections/b",
                    "--endpoint",
                    endpoint,
                ],
                capture_output=True,
                text=True,
                cwd=REPO,
                timeout=60,
            )
            assert out.returncode == 0, out.stderr
            assert "replayed 21 messages" in out.stdout
            time.sleep(0.3)
            procs.stop("recorder")
    finally:
        procs.kill_all()
    got = [m for m in Recording(tmp_path / "out.mcap").messages() if m.topic.startswith("mot/0000/detections/")]
    assert [(m.topic, m.data) for m in got] == [("mot/0000/detections/b", p) for p in payloads]
    # the 1 s of the recording as received again (so the command's own start-up does not count)
    span_s = (got[-1].log_time - got[0].log_time) / 1e9
    assert min_s <= span_s <= max_s


@pytest.mark.pipeline
def test_replayed_detections_give_byte_identical_tracks_and_identical_metrics(tmp_path, kitti_root):
    original, replayed = tmp_path / "original.mcap", tmp_path / "replayed.mcap"
    (tmp_path / "run2").mkdir()
    first, second = Processes(tmp_path), Processes(tmp_path / "run2")
    try:
        with hub() as endpoint:
            first.node(
                "recorder",
                "recorder",
                endpoint,
                "--out",
                str(original),
                "--until-gone",
                "tracker,evaluator",
                "--linger",
                "0.3",
            )
            first.node("evaluator", "evaluator", endpoint)
            first.node("tracker", "tracker", endpoint)
            first.node(
                "detector_replay",
                "detector_replay",
                endpoint,
                "--data",
                str(kitti_root),
                "--seqs",
                SEQS,
                "--wait-for",
                "tracker,evaluator,recorder",
            )
            for name in ("detector_replay", "tracker", "evaluator", "recorder"):
                first.wait(name, 120)
        with (
            hub() as endpoint
        ):  # a fresh bus and fresh tracker and evaluator processes: nothing of the first run is around
            second.node(
                "recorder",
                "recorder",
                endpoint,
                "--out",
                str(replayed),
                "--until-gone",
                "tracker,evaluator",
                "--linger",
                "0.3",
            )
            second.node("evaluator", "evaluator", endpoint)
            second.node("tracker", "tracker", endpoint)
            second.start(
                "replay",
                "-m",
                "mot3d.cli",
                "replay",
                str(original),
                "--rate",
                "max",
                "--endpoint",
                endpoint,
                "--keys",
                "mot/*/detections/**,mot/*/groundtruth,mot/*/eos/detector_replay",
                "--wait-for",
                "tracker,evaluator,recorder",
                "--linger-for",
                "tracker,evaluator",
            )
            for name in ("replay", "tracker", "evaluator", "recorder"):
                second.wait(name, 120)
    finally:
        first.kill_all()
        second.kill_all()
    original_payloads, replayed_payloads = recorded_payloads(original), recorded_payloads(replayed)
    tracks = [m for m in original_payloads if m[0].endswith("/tracks")]
    assert len(tracks) == 154 + 144
    assert [m for m in replayed_payloads if m[0].endswith("/tracks")] == tracks
    assert [m for m in replayed_payloads if "/detections/" in m[0]] == [
        m for m in original_payloads if "/detections/" in m[0]
    ]
    for seq in SEQS.split(","):
        assert track_file(replayed, seq) == track_file(original, seq) != ""

    def final_metrics(path):
        (final,) = [m for t, m in recorded(path, "mot/@metrics/evaluator") if m.final]
        return final.classes, final.frames_evaluated, final.frames_without_tracks

    assert final_metrics(replayed) == final_metrics(original)
    assert final_metrics(original)[1] == {"0000": 154, "0003": 144}


def track_file(path, seq: str) -> str:
    """The KITTI result file `mot3d run` writes from the recorded tracks of one stream."""
    from mot3d.dataset_run import tracks_text

    return tracks_text({m.header.frame: m for t, m in recorded(path, f"mot/{seq}/tracks")})
