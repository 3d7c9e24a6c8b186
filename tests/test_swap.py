"""Detector swap mid-run: examples/noisy_detector.py republishes the PointRCNN detections perturbed
as another source and asks the running tracker to switch to it; the tracker follows within 2
frames and the evaluator reports both sources' segments (real processes over a Zenoh hub)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from record_support import Processes, hub, recorded

from pipeline import codecs, control

SWITCH_AT = 80


def test_switch_request_parsing():
    assert control.SwitchRequest.parse(b'{"detector": "noisy"}') == control.SwitchRequest("noisy")
    assert control.SwitchRequest.parse(b'{"detector": "noisy", "stream": "0000"}').stream == "0000"
    for bad in (
        b"",
        b"[]",
        b'{"detector": ""}',
        b'{"detector": "a/b"}',
        b'{"detector": "x", "frame": 3}',
        b'{"detector": "x", "stream": 1}',
    ):
        with pytest.raises(ValueError):
            control.SwitchRequest.parse(bad)
    request = control.SwitchRequest("noisy", "0003")
    assert control.SwitchRequest.parse(request.payload()) == request


@pytest.mark.pipeline
def test_detector_swap_mid_run_is_followed_and_evaluated_per_source(tmp_path, kitti_root):
    out = tmp_path / "swap.mcap"
    procs = Processes(tmp_path)
    try:
        with hub() as endpoint:
            procs.node(
                "recorder",
                "recorder",
                endpoint,
                "--out",
                str(out),
                "--until-gone",
                "tracker,evaluator",
                "--linger",
                "0.3",
            )
            procs.node("evaluator", "evaluator", endpoint, "--period", "0.5")
            procs.node("tracker", "tracker", endpoint, "--eos-from", "noisy_detector")
            procs.start(
                "noisy_detector",
                "examples/noisy_detector.py",
                "--endpoint",
                endpoint,
                "--switch-tracker",
                "tracker",
                "--switch-at-frame",
                str(SWITCH_AT),
            )
            procs.node(
                "detector_replay",
                "detector_replay",
                endpoint,
                "--data",
                str(kitti_root),
                "--seqs",
                "0000,0003",
                "--rate",
                "100",
                "--wait-for",
                "tracker,evaluator,noisy_detector,recorder",
            )
            for name in ("detector_replay", "noisy_detector", "tracker", "evaluator", "recorder"):
                procs.wait(name, 90)
    finally:
        procs.kill_all()

    reply = json.loads(re.search(r"reply: (\{.*\})", procs.log("noisy_detector")).group(1))
    assert reply["ok"] and reply["detector"] == "noisy"
    asked_after = reply["previous"]["0000"]["last_frame"]  # the tracker's last tracked frame when asked
    assert reply["previous"]["0000"]["source"] == "pointrcnn"

    messages = recorded(out)
    switches = [
        (m.header.stream, m.header.frame, m.detector, m.previous)
        for t, m in messages
        if isinstance(m, control.SourceSwitch)
    ]
    (switch_frame,) = [f for s, f, d, p in switches if s == "0000" and d == "noisy"]
    assert switches == [
        ("0000", 0, "pointrcnn", ""),
        ("0000", switch_frame, "noisy", "pointrcnn"),
        ("0003", 0, "noisy", ""),
    ]
    assert 40 <= asked_after < switch_frame <= asked_after + 2  # mid-run, and followed within 2 frames

    tracks = [m for t, m in messages if isinstance(m, codecs.Tracks) and m.header.stream == "0000"]
    assert [t.header.frame for t in tracks] == list(range(154))  # every frame tracked, across the switch

    def final(key):
        return [m for t, m in messages if t == key and isinstance(m, codecs.Metrics) and m.final][-1]

    overall, pointrcnn, noisy = (
        final("mot/@metrics/evaluator"),
        final("mot/@metrics/evaluator/pointrcnn"),
        final("mot/@metrics/evaluator/noisy"),
    )
    assert overall.frames_evaluated == {"0000": 154, "0003": 144}
    assert pointrcnn.frames_evaluated == {"0000": switch_frame}
    assert noisy.frames_evaluated == {"0000": 154 - switch_frame, "0003": 144}
    # the perturbed detector is visibly worse (the cyclist of 0000 is tracked across the switch)
    assert noisy.classes["cyclist"]["MOTA"] < pointrcnn.classes["cyclist"]["MOTA"] - 0.1
    assert noisy.classes["cyclist"]["MOTP"] < pointrcnn.classes["cyclist"]["MOTP"] - 0.1


@pytest.mark.pipeline
def test_swap_launch_file_runs_and_records_both_segments(tmp_path, kitti_root):
    from pipeline.launcher import Launcher, load_launch_file

    path = Path(__file__).resolve().parents[1] / "launch" / "swap.yaml"
    config = load_launch_file(path, params={"data": str(kitti_root), "out": str(tmp_path)})
    config.endpoint = "auto"
    nodes = {n.name: n for n in config.nodes}
    assert nodes["noisy_detector"].node == "examples/noisy_detector.py"
    assert nodes["recorder"].args["out"] == str(tmp_path / "recording.mcap") and config.log_dir == f"{tmp_path}/logs"
    nodes["detector_replay"].args.update(rate=100)  # faster than the file's 20 frames/s
    assert Launcher(config, echo=False).run() == 0
    finals = {t: m for t, m in recorded(tmp_path / "recording.mcap", "mot/@metrics/") if m.final}
    assert set(finals) == {"mot/@metrics/evaluator", "mot/@metrics/evaluator/pointrcnn", "mot/@metrics/evaluator/noisy"}
    assert finals["mot/@metrics/evaluator"].frames_evaluated == {"0000": 154, "0003": 144}
