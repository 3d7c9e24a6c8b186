"""The streaming pipeline end to end: real node processes over a real Zenoh hub on 127.0.0.1,
on two shared KITTI train sequences, compared with the offline `mot3d track` and `mot3d eval`."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from mot3d.cli import main as mot3d
from mot3d.dataset_run import RunOptions, run_dataset
from nodes.evaluator.config import EvalConfig
from nodes.evaluator.engine import IncrementalEvaluator
from nodes.evaluator.loading import load_ground_truth, load_results
from nodes.evaluator.offline import evaluate_kitti
from nodes.evaluator.report import json_ready
from nodes.recorder.mcap_writer import RecordingWriter
from pipeline import bus, codecs

pytestmark = pytest.mark.pipeline

SEQS = ["0000", "0002"]
FRAMES = {"0000": 154, "0002": 233}
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def offline_tracks(kitti_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("offline")
    assert mot3d(["track", "--data", str(kitti_root), "--seqs", ",".join(SEQS), "--out", str(out)]) == 0
    return out / "data_0"


def offline_metrics(kitti_root, results_dir) -> dict:
    evaluation = evaluate_kitti(
        kitti_root, results_dir, SEQS, ("car", "pedestrian", "cyclist"), EvalConfig.from_mode("default")
    )
    return json.loads(json.dumps(json_ready(evaluation)))


def test_mot3d_run_equals_offline_track_and_eval(kitti_root, offline_tracks, tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run(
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
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for seq in SEQS:
        streamed = (out / "data_0" / f"{seq}.txt").read_text()
        assert streamed == (offline_tracks / f"{seq}.txt").read_text()
        assert len(streamed.splitlines()) > 100
    # the final streamed metrics are exactly the offline evaluation of those tracks
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics.pop("verdict") == {"complete": True, "problems": []}
    assert metrics == offline_metrics(kitti_root, out / "data_0")
    run = json.loads((out / "run.json").read_text())
    assert run["verdict"]["complete"] and run["verdict"]["problems"] == []
    assert run["gaps"] == {} and run["rejected"] == {}
    assert run["frames_evaluated"] == FRAMES and run["frames_without_tracks"] == {"0000": 0, "0002": 0}
    # every node (the three of the pipeline, and whatever else `mot3d run` adds) ran once and finished
    launcher = run["launcher"]
    nodes = set(launcher["restarts"])
    assert {"evaluator", "tracker", "detector_replay"} <= nodes
    assert launcher["exit_code"] == 0 and set(launcher["restarts"].values()) == {0}
    assert {e for e in launcher["events"] if e.endswith("finished")} == {f"{n} finished" for n in nodes}
    health = json.loads((out / "health.json").read_text())
    assert sorted(h["node"] for h in health) == sorted(nodes)
    for h in health:
        assert not _alive(h["pid"])
    assert {f.name for f in (out / "logs").iterdir()} == {"launcher.log"} | {f"{n}.log" for n in nodes}


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.fixture(scope="module")
def paced_run(kitti_root, tmp_path_factory):
    """The pipeline at 50 frames/s with metrics every 0.2 s, every message on the bus recorded;
    the tracker keeps warm every 1 ms between frames (--keep-warm-ms; at 100 frames/s and more,
    the quiet band around the next arrival, a ms or two each side, leaves little of the window)."""
    options = RunOptions.for_dataset(
        data=str(kitti_root),
        seqs=SEQS,
        rate=50.0,
        metrics_period=0.2,
        keep_warm_ms=1.0,
        log_dir=str(tmp_path_factory.mktemp("paced") / "logs"),
    )
    result = run_dataset(options, echo=False, record_all=True)
    assert result.exit_code == 0, result.launcher.events
    return result


def test_every_published_message_matches_its_schema(paced_run):
    seen = {}
    for kind in ("all", "health", "metrics"):
        for _, _key, payload in paced_run.collector.received[kind]:
            obj = codecs.unpack(payload)
            codecs.validate_against_schema(obj)
            name = obj["header"]["schema"]
            if name in codecs.MESSAGE_TYPES:
                codecs.decode_any(payload)
            seen[name] = seen.get(name, 0) + 1
    assert seen["mot3d.detections"] == seen["mot3d.groundtruth"] == seen["mot3d.tracks"] == sum(FRAMES.values())
    assert seen["mot3d.end_of_stream"] == 4  # replay and tracker, per sequence
    assert seen["mot3d.metrics"] >= 3 and seen["mot3d.health"] >= 6


def test_no_reliable_subscriber_saw_a_gap(paced_run):
    final = paced_run.collector.final_health()
    assert sorted(final) == ["detector_replay", "evaluator", "tracker"]
    for node, processes in final.items():
        (health,) = processes
        assert health.gaps == {} and health.publisher_resets == {} and health.rejected == {}, node
    assert final["tracker"][0].received["mot3d.detections"] == sum(FRAMES.values())
    assert final["evaluator"][0].received["mot3d.tracks"] == sum(FRAMES.values())


def test_keeping_warm_between_frames_leaves_the_tracks_as_they_are(paced_run, offline_tracks, tmp_path):
    """The keep-warm (the last frame tracked again on a scratch tracker while no frame arrives)
    ran between the frames, and the tracks are mot3d track's, byte for byte."""
    (tracker,) = paced_run.collector.final_health()["tracker"]
    assert tracker.extra["warm_ups"] > 50  # 20 ms between frames: from 15 ms to the band, one or two in each
    paced_run.collector.write(tmp_path, SEQS)
    for seq in SEQS:
        assert (tmp_path / "data_0" / f"{seq}.txt").read_text() == (offline_tracks / f"{seq}.txt").read_text()


def test_the_replay_keeps_its_rate_from_one_stream_to_the_next(paced_run):
    """At 50 frames/s the next stream's first frame comes a period (20 ms) after the last
    stream's last one, its end of stream between them: not right after the end, where the
    nodes' end-of-stream work would meet it on its way."""
    stamps = {}
    for _, key, payload in paced_run.collector.received["all"]:
        if "/detections/" in key:
            header = codecs.unpack(payload)["header"]
            stamps[(header["stream"], header["frame"])] = header["stamp_ns"]
    gap_ms = (stamps[("0002", 0)] - stamps[("0000", FRAMES["0000"] - 1)]) / 1e6
    assert 19.0 <= gap_ms <= 30.0, gap_ms


def test_mid_stream_metrics_equal_offline_evaluation_of_the_frames_seen(kitti_root, paced_run, tmp_path):
    metrics = paced_run.collector.metrics()
    assert metrics[-1].final and not any(m.final for m in metrics[:-1])
    final_at = paced_run.collector.final_metrics_received_ns()  # what mot3d bench pipeline times
    assert final_at == paced_run.collector.received["metrics"][-1][0]
    assert final_at > max(t for t, _, _ in paced_run.collector.received["tracks"])
    partial = [m for m in metrics if not m.final and 0 < sum(m.frames_evaluated.values()) < sum(FRAMES.values())]
    assert partial, "no running metrics message mid-stream"
    message = partial[len(partial) // 2]
    # the tracks received, as files, then the offline engine on exactly the frames evaluated
    results = tmp_path / "data_0"
    paced_run.collector.write(tmp_path, SEQS)
    engine = IncrementalEvaluator(EvalConfig.from_mode("default"), ("car", "pedestrian", "cyclist"))
    for seq, n in message.frames_evaluated.items():
        gt = load_ground_truth(kitti_root / "label_02" / f"{seq}.txt", FRAMES[seq])
        res = load_results(results / f"{seq}.txt", FRAMES[seq])
        engine.add_sequence(seq, n, gt.select(gt.frame < n), res.select(res.frame < n))
    assert message.classes == json.loads(json.dumps(json_ready(engine.metrics())))
    assert metrics[-1].classes == offline_metrics(kitti_root, results)


def test_killed_tracker_is_restarted_and_resumes_as_if_it_never_stopped(kitti_root, offline_tracks, tmp_path):
    """Its snapshot (mot/@state/tracker/<stream>) and the replay's cached detections let the
    restarted tracker continue: the same tracks, the same metrics as without the kill."""

    def kill_tracker_mid_stream(launcher, collector):
        while len(collector.received["tracks"]) < 60:
            time.sleep(0.01)
        os.kill(launcher.pid("tracker"), signal.SIGKILL)

    options = RunOptions.for_dataset(data=str(kitti_root), seqs=SEQS, rate=100.0, log_dir=str(tmp_path / "logs"))
    result = run_dataset(options, echo=False, on_start=kill_tracker_mid_stream)
    assert result.exit_code == 0, result.launcher.events
    assert result.launcher.children["tracker"].restarts == 1
    assert any(e.startswith("tracker exited with code -9: restarting") for e in result.launcher.events)

    final = result.collector.metrics()[-1]
    assert final.final and final.frames_evaluated == FRAMES
    assert final.frames_without_tracks == {"0000": 0, "0002": 0}
    (restarted,) = result.collector.final_health()["tracker"]  # the killed process never said goodbye
    assert restarted.restarts == 1 and restarted.extra["streams_restored"] >= 1
    assert "frames_missed" not in restarted.extra
    result.collector.write(tmp_path, SEQS)
    for seq in SEQS:
        assert (tmp_path / "data_0" / f"{seq}.txt").read_text() == (offline_tracks / f"{seq}.txt").read_text()
    assert final.classes == offline_metrics(kitti_root, offline_tracks)


# each malformed case, as a change of a valid message's msgpack map (None: not msgpack at all)
MALFORMED = {
    "not_msgpack": None,
    "schema_version": lambda o: o["header"].update(version=99),
    "missing_field": lambda o: o.pop("boxes"),
    "non_finite": lambda o: o.update(boxes=_array(np.full((1, 7), np.nan))),
    "bad_shape": lambda o: o.update(boxes=_array(np.zeros((3, 7)))),  # 3 boxes, 1 of everything else
}


def _array(values: np.ndarray) -> dict:
    return {"dtype": "float64", "shape": list(values.shape), "data": values.astype("<f8").tobytes()}


def malformed(good: codecs.Message, reason: str) -> bytes:
    import msgpack

    if MALFORMED[reason] is None:
        return b"\xc1\xc1 this is not msgpack"
    obj = codecs.to_obj(good)
    MALFORMED[reason](obj)
    return msgpack.packb(obj, use_bin_type=True)


def intruder_messages() -> dict[str, codecs.Message]:
    """A valid detections and ground-truth message of one object, the base of the malformed ones."""

    def header(cls):
        return codecs.Header(cls.SCHEMA, 1, "0000", 5, time.time_ns(), 0, "intruder", "ego")

    one = dict(boxes=np.ones((1, 7)), classes=["Car"])
    return {
        bus.detections_key("0000", "pointrcnn"): codecs.Detections(header(codecs.Detections), scores=np.ones(1), **one),
        bus.groundtruth_key("0000"): codecs.GroundTruth(
            header(codecs.GroundTruth),
            ids=np.array([7]),
            truncation=np.zeros(1),
            occlusion=np.zeros(1),
            alpha=np.zeros(1),
            bbox2d=np.ones((1, 4)),
            dontcare_bbox2d=np.zeros((0, 4)),
            **one,
        ),
    }


def test_malformed_payloads_are_logged_counted_and_skipped(kitti_root, offline_tracks, tmp_path):
    sent, sessions = [], []

    def inject(launcher, collector):
        session = bus.open_client(launcher.endpoint)
        sessions.append(session)  # closed after the run: closed at once it could drop what it still queues
        while len(collector.received["tracks"]) < 20:
            time.sleep(0.005)
        for key, good in intruder_messages().items():
            for reason in MALFORMED:
                session.put(key, malformed(good, reason))
                sent.append((key, reason))

    options = RunOptions.for_dataset(data=str(kitti_root), seqs=SEQS, rate=200.0, log_dir=str(tmp_path / "logs"))
    try:
        result = run_dataset(options, echo=False, on_start=inject)
    finally:
        for session in sessions:
            session.close()
    assert result.exit_code == 0, result.launcher.events
    assert len(sent) == 2 * len(MALFORMED)
    health = result.collector.final_health()
    for node, key in (("tracker", "mot/0000/detections/pointrcnn"), ("evaluator", "mot/0000/groundtruth")):
        (final,) = health[node]
        assert final.rejected == {reason: 1 for reason in MALFORMED}, node
        assert final.gaps == {} and final.publisher_resets == {}, node
        log = (tmp_path / "logs" / f"{node}.log").read_text().splitlines()
        for reason in MALFORMED:
            assert len([line for line in log if f"rejected a message on {key}: {reason}:" in line]) == 1, (node, reason)
    # nothing of it reached the tracks or the metrics
    result.collector.write(tmp_path, SEQS)
    for seq in SEQS:
        assert (tmp_path / "data_0" / f"{seq}.txt").read_text() == (offline_tracks / f"{seq}.txt").read_text()
    assert result.collector.metrics()[-1].classes == offline_metrics(kitti_root, offline_tracks)


@pytest.mark.parametrize(
    "command",
    [
        ["-m", "nodes.detector_replay", "--data", "{data}", "--seqs", "0000"],
        ["-m", "nodes.viewer", "--port", "0"],
        ["-m", "mot3d.cli", "replay", "{recording}"],
    ],
    ids=["detector_replay", "viewer", "mot3d replay"],
)
def test_a_waiter_whose_node_never_comes_up_stops_after_its_wait_timeout_and_says_why(kitti_root, tmp_path, command):
    """A consumer may be slow to announce itself the first time (the tracker compiles its kernels
    first when their cache is stale): each program that waits for nodes (--wait-for) waits
    --wait-timeout s, then exits 1 with one error line: the node it waited for, the option, and
    what to do about a slow first start (bus.SLOW_START_HINT); no traceback."""
    recording = tmp_path / "one.mcap"
    writer = RecordingWriter(recording)
    writer.write("mot/0000/detections/a", b"\x80", log_time_ns=10**18)
    writer.close()
    endpoint = bus.free_endpoint()
    hub = bus.open_hub(endpoint)
    try:
        started = time.monotonic()
        done = subprocess.run(
            [sys.executable]
            + [part.format(data=kitti_root, recording=recording) for part in command]
            + ["--endpoint", endpoint, "--wait-for", "nobody", "--wait-timeout", "1"],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=120,
        )
    finally:
        hub.close()
    output = done.stdout + done.stderr
    assert done.returncode == 1, output
    assert "error: node(s) nobody did not come up within 1 s (--wait-timeout)" in output
    assert "`mot3d compile` does that once, ahead" in output
    assert "Traceback" not in output
    assert time.monotonic() - started < 60
