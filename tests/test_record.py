"""The recorder: MCAP layout, self-contained schemas, truncated files, and real recorder processes
over a Zenoh hub on loopback (everything recorded; a SIGKILLed recorder leaves a readable prefix)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import jsonschema
import numpy as np
import pytest
from record_support import REPO, Processes, hub, recorded_payloads, wait_alive, wait_until

from nodes.recorder.mcap_writer import RecordingWriter, WriterConfig
from pipeline import bus, codecs
from pipeline.mcap_io import Recording, bundled_schema, summarize


def detections(stream: str, frame: int, seq: int, n: int = 3) -> codecs.Detections:
    header = codecs.Header(codecs.Detections.SCHEMA, 1, stream, frame, 1_000_000_000 + frame, seq, "pointrcnn", "ego")
    rng = np.random.default_rng(frame)
    return codecs.Detections(header, boxes=rng.normal(size=(n, 7)), scores=rng.random(n), classes=["Car"] * n)


def test_writer_round_trip_keeps_payloads_times_and_sequence_numbers(tmp_path):
    path = tmp_path / "r.mcap"
    writer = RecordingWriter(path)
    payloads = [codecs.encode(detections("0000", f, seq=f)) for f in range(5)]
    for f, payload in enumerate(payloads):
        writer.write("mot/0000/detections/pointrcnn", payload, log_time_ns=2_000_000_000 + f)
    writer.write("mot/0000/garbage", b"\xc1 not msgpack", log_time_ns=3_000_000_000)
    writer.close()

    messages = list(Recording(path).messages())
    assert [m.data for m in messages] == payloads + [b"\xc1 not msgpack"]
    assert [m.log_time for m in messages[:5]] == [2_000_000_000 + f for f in range(5)]
    assert [m.publish_time for m in messages[:5]] == [1_000_000_000 + f for f in range(5)]
    assert [m.sequence for m in messages[:5]] == list(range(5))
    assert {m.schema_name for m in messages} == {"mot3d.detections", ""}

    from mcap.reader import make_reader

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    channels = {c.topic: c for c in summary.channels.values()}
    assert set(channels) == {"mot/0000/detections/pointrcnn", "mot/0000/garbage"}
    assert {c.message_encoding for c in channels.values()} == {"msgpack"}
    schema = summary.schemas[channels["mot/0000/detections/pointrcnn"].schema_id]
    assert (schema.name, schema.encoding) == ("mot3d.detections", "jsonschema")
    assert channels["mot/0000/garbage"].schema_id == 0
    assert summary.statistics.message_count == 6


def test_channel_schema_is_self_contained():
    validator = jsonschema.Draft202012Validator(json.loads(bundled_schema("mot3d.detections")))
    good = codecs.to_jsonable(codecs.to_obj(detections("0000", 0, 0)))
    validator.validate(good)
    bad = dict(good)
    del bad["boxes"]
    with pytest.raises(jsonschema.ValidationError, match="boxes"):
        validator.validate(bad)


def test_truncated_file_reads_up_to_the_last_complete_chunk(tmp_path):
    path = tmp_path / "r.mcap"
    writer = RecordingWriter(path, WriterConfig(chunk_size=10**9))
    for f in range(30):
        writer.write("mot/0000/detections/pointrcnn", codecs.encode(detections("0000", f, seq=f)))
        if f % 10 == 9:
            writer.flush()  # chunks of frames 0-9, 10-19, 20-29
    writer.close()
    data = path.read_bytes()
    whole = [m.data for m in Recording(path).messages()]
    assert len(whole) == 30
    for cut, expected in ((len(data) - 1, 30), (len(data) * 2 // 3, 10), (len(data) // 2, 10), (200, 0)):
        (tmp_path / "cut.mcap").write_bytes(data[:cut])
        recording = Recording(tmp_path / "cut.mcap")
        got = [m.data for m in recording.messages()]
        assert recording.truncated
        assert got == whole[: len(got)]
        assert len(got) >= expected


def test_summary_counts_missing_duplicate_and_reset_sequence_numbers(tmp_path):
    path = tmp_path / "r.mcap"
    writer = RecordingWriter(path)
    for seq in (0, 1, 3, 3, 4, 0, 1):
        writer.write("mot/0000/detections/pointrcnn", codecs.encode(detections("0000", seq, seq)))
    writer.close()
    summary = summarize(path)
    (publisher,) = summary.publishers.values()
    assert (publisher.messages, publisher.missing, publisher.duplicates, publisher.resets) == (7, 1, 1, 1)
    assert not publisher.complete and not summary.truncated


def test_record_info_names_a_file_that_is_not_mcap(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    out = subprocess.run(
        [sys.executable, "-m", "mot3d.cli", "record", "--info", str(bad)], capture_output=True, text=True, cwd=REPO
    )
    assert out.returncode == 2
    assert f"{bad}: not an MCAP file" in out.stderr


# ------------------------------------------------------------------------------------------------
# real recorder processes


def publish_frames(session, n_frames: int, streams=("0000", "0001"), points: int = 0) -> dict[str, list[bytes]]:
    """Publish detections (and point clouds) of n_frames frames per stream; returns key -> payloads."""
    publishers, sent = {}, {}
    for f in range(n_frames):
        for s in streams:
            items = [(bus.detections_key(s, "pointrcnn"), detections(s, f, 0))]
            if points:
                header = codecs.Header(codecs.PointCloud.SCHEMA, 1, s, f, time.time_ns(), 0, "lidar", "velodyne")
                items.append((bus.points_key(s), codecs.PointCloud(header, np.zeros((points, 4), np.float32))))
            for key, message in items:
                publisher = publishers.get(key) or publishers.setdefault(
                    key, bus.Publisher(session, key, reliable=True)
                )
                sent.setdefault(key, []).append(publisher.put(message))
    return sent


@pytest.mark.pipeline
def test_recorder_process_records_every_message(tmp_path):
    procs = Processes(tmp_path)
    out = tmp_path / "rec.mcap"
    try:
        with hub() as endpoint:
            procs.node("recorder", "recorder", endpoint, "--out", str(out))
            wait_alive(endpoint, ["recorder"])
            session = bus.open_client(endpoint)
            sent = publish_frames(session, 300, points=20_000)
            wait_until(
                lambda: "recorded" in procs.log("recorder") or out.stat().st_size > 0, 10, "the recorder's first flush"
            )
            time.sleep(0.5)
            procs.stop("recorder")
            session.close()  # after: a session closed at once drops what its queues still hold (the last frame)
    finally:
        procs.kill_all()
    got = recorded_payloads(out)
    for key, payloads in sent.items():
        assert [p for t, p in got if t == key] == payloads, key
    summary = summarize(out)
    assert not summary.truncated
    for (topic, source), publisher in summary.publishers.items():
        assert publisher.complete, (topic, source, publisher)
    assert summary.channels["mot/0000/points"].messages == 300
    assert "mot/@health/recorder" in summary.channels  # the health keys are recorded too


@pytest.mark.pipeline
def test_sigkilled_recorder_leaves_a_readable_prefix(tmp_path):
    procs = Processes(tmp_path)
    out = tmp_path / "rec.mcap"
    try:
        with hub() as endpoint:
            recorder = procs.node("recorder", "recorder", endpoint, "--out", str(out), "--flush-interval", "0.05")
            wait_alive(endpoint, ["recorder"])
            session = bus.open_client(endpoint)
            key = bus.detections_key("0000", "pointrcnn")
            publisher = bus.Publisher(session, key, reliable=True)
            sent = []
            for f in range(100_000):
                sent.append(publisher.put(detections("0000", f, 0)))
                time.sleep(0.0005)
                if f == 2000:
                    recorder.send_signal(signal.SIGKILL)
                    recorder.wait(5)
                if f > 2200:
                    break
            session.close()
    finally:
        procs.kill_all()
    recording = Recording(out)
    got = [m.data for m in recording.messages() if m.topic == key]
    assert recording.truncated
    assert 500 < len(got) <= 2001
    assert got == sent[: len(got)]

    info = subprocess.run(
        [sys.executable, "-m", "mot3d.cli", "record", "--info", str(out), "--json"],
        capture_output=True,
        text=True,
        cwd=REPO,
    )
    assert info.returncode == 0, info.stderr
    report = json.loads(info.stdout)
    assert report["truncated"] is True
    assert report["channels"][key]["messages"] == len(got)
    (publisher_report,) = [p for p in report["publishers"] if p["topic"] == key]
    assert publisher_report["complete"] and publisher_report["last_seq"] == len(got) - 1
