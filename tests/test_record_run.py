"""`mot3d run` records by default: every message of the run is in OUT/recording.mcap — per publisher
complete sequence numbers, no duplicates, as many messages as each node says it published."""

from __future__ import annotations

import json
import subprocess
import sys
from collections import Counter

import pytest
from record_support import REPO, recorded
from test_replay import track_file

from pipeline.mcap_io import Recording, peek_header, summarize

SEQS = ("0000", "0003")


@pytest.mark.pipeline
def test_mot3d_run_records_every_message(tmp_path, kitti_root):
    out = tmp_path / "run"
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "mot3d.cli",
            "run",
            "--data",
            str(kitti_root),
            "--seqs",
            ",".join(SEQS),
            "--out",
            str(out),
            "--quiet",
        ],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=180,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    recording = out / "recording.mcap"
    summary = summarize(recording)
    assert not summary.truncated and summary.unreadable_headers == 0
    for (topic, source), publisher in summary.publishers.items():
        assert publisher.complete, (topic, source, publisher)
    for seq, frames in zip(SEQS, (154, 144)):
        for topic in (f"mot/{seq}/detections/pointrcnn", f"mot/{seq}/groundtruth", f"mot/{seq}/tracks"):
            assert summary.channels[topic].messages == frames, topic
        assert summary.channels[f"mot/{seq}/eos/detector_replay"].messages == 1

    # as many messages per node and type as its last health message says it published (a detections
    # message names its key's source, pointrcnn, not the node: schemas/README.md section 5)
    recorded_counts = Counter()
    for m in Recording(recording).messages():
        header = peek_header(m.data)
        node = "detector_replay" if header["schema"] == "mot3d.detections" else header["source"]
        assert header["source"] == ("pointrcnn" if header["schema"] == "mot3d.detections" else node)
        recorded_counts[node, header["schema"]] += 1
    for health in json.loads((out / "health.json").read_text()):
        for schema, count in health["published"].items():
            assert recorded_counts[health["node"], schema] == count, (health["node"], schema)

    # the recorded tracks are the tracks of the run's result files, and the final metrics its metrics.json
    for seq in SEQS:
        assert track_file(recording, seq) == (out / "data_0" / f"{seq}.txt").read_text()
    (final,) = [
        m for t, m in recorded(recording, "mot/@metrics/evaluator") if t == "mot/@metrics/evaluator" and m.final
    ]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics.pop("verdict")["complete"] and final.classes == metrics
