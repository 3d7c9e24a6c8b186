"""Fault injection: every fault of issue 15's table, on real node processes over a real hub, each
either leaving the final tracks and metrics identical to the clean run (the offline `mot3d track`
+ `mot3d eval`, which the streamed run equals) with exit code 0, or ending with a non-zero exit
code and a verdict that names the fault; never exit code 0 with other numbers, never a hang, never
a process left behind.

The faults come from a tiny zenoh client connected to the run's hub (its endpoint is on the first
line of OUT/.partial/logs/launcher.log, or the launcher's `endpoint` in `on_start`), from signals
to the node processes (their pids: the launcher's "started <node> (pid N)" lines), or from the
environment (a full file system: a 600 KiB tmpfs). Two short train sequences, paced at 100
frames/s, so that a fault lands mid-run. Several table rows that send the pipeline wrong
messages share one run (each has its own test of what it was rejected for); the reference is
computed once per module."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from mot3d.cli import main as mot3d
from mot3d.commands.run import run_and_write
from mot3d.dataset_run import RunOptions
from nodes.evaluator.config import EvalConfig
from nodes.evaluator.offline import evaluate_kitti
from nodes.evaluator.report import json_ready
from pipeline import bus, codecs, control

pytestmark = pytest.mark.pipeline

SEQS = ["0017", "0003"]
FRAMES = {"0017": 145, "0003": 144}
RATE = 100.0
REPO = Path(__file__).resolve().parents[1]
STOP_S = 15.0


# ----------------------------------------------------------------------------------------------
# the reference and the runs


@pytest.fixture(scope="module")
def clean(kitti_root, tmp_path_factory):
    """The clean result: `mot3d track` and its offline evaluation (what a clean `mot3d run` gives)."""
    out = tmp_path_factory.mktemp("clean")
    assert mot3d(["track", "--data", str(kitti_root), "--seqs", ",".join(SEQS), "--out", str(out)]) == 0
    evaluation = evaluate_kitti(
        kitti_root, out / "data_0", SEQS, ("car", "pedestrian", "cyclist"), EvalConfig.from_mode("default")
    )
    tracks = {seq: (out / "data_0" / f"{seq}.txt").read_text() for seq in SEQS}
    return tracks, json.loads(json.dumps(json_ready(evaluation)))


def run_in_process(kitti_root, out: Path, on_start, **kw):
    """`mot3d run` as its command runs it (run_and_write), with `on_start(launcher, collector)`."""
    options = RunOptions.for_dataset(
        data=str(kitti_root),
        seqs=SEQS,
        **{"rate": RATE, **kw},
        log_dir=str(out / "logs"),
        record=str(out / "recording.mcap"),
    )
    return run_and_write(options, out, echo=False, on_start=on_start)


def assert_identical(out: Path, clean) -> None:
    tracks, metrics = clean
    for seq in SEQS:
        assert (out / "data_0" / f"{seq}.txt").read_text() == tracks[seq], seq
    written = json.loads((out / "metrics.json").read_text())
    assert written.pop("verdict") == {"complete": True, "problems": []}
    assert written == metrics


def wait_tracks(collector, n: int, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while len(collector.received["tracks"]) < n:
        assert time.monotonic() < deadline, "the run never got going"
        time.sleep(0.01)


def final_health(result, node: str) -> codecs.Health:
    return result.collector.final_health()[node][-1]


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def assert_all_gone(pids, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while any(alive(p) for p in pids):
        assert time.monotonic() < deadline, f"left behind: {[p for p in pids if alive(p)]}"
        time.sleep(0.1)


# ----------------------------------------------------------------------------------------------
# `mot3d run` as a command (rows 10, 11, 12, 14)


class Cli:
    """`mot3d run` in its own process, with what its launcher log says (hub endpoint, pids)."""

    def __init__(self, kitti_root, out: Path, *extra: str):
        self.out = out
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "mot3d.cli", "run", "--data", str(kitti_root), "--seqs", ",".join(SEQS)]
            + ["--rate", str(RATE), "--out", str(out), "--quiet", *extra],
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )

    def launcher_log(self) -> str:
        for folder in (self.out / ".partial" / "logs", self.out / "logs"):
            try:
                return (folder / "launcher.log").read_text()
            except OSError:
                continue
        return ""

    def pids(self) -> dict[str, int]:
        return {name: int(pid) for name, pid in re.findall(r"started (\w+) \(pid (\d+)", self.launcher_log())}

    def endpoint(self, timeout: float = 60.0) -> str:
        deadline = time.monotonic() + timeout
        while not (found := re.search(r"hub listening on (\S+)", self.launcher_log())):
            assert time.monotonic() < deadline and self.proc.poll() is None, "mot3d run did not start its hub"
            time.sleep(0.05)
        return found.group(1)

    def wait_tracks(self, n: int, timeout: float = 120.0) -> None:
        """Until `n` tracks messages went over the run's hub (a client of our own counts them)."""
        session = bus.open_client(self.endpoint())
        seen = []
        sub = session.declare_subscriber("mot/*/tracks", lambda s: seen.append(1))
        deadline = time.monotonic() + timeout
        try:
            while len(seen) < n:
                assert time.monotonic() < deadline and self.proc.poll() is None, "the run never got going"
                time.sleep(0.01)
        finally:
            sub.undeclare()
            session.close()

    def finish(self, timeout: float = 120.0) -> tuple[int, str]:
        output, _ = self.proc.communicate(timeout=timeout)
        return self.proc.returncode, output

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


@pytest.fixture
def cli_runs():
    started: list[Cli] = []
    yield started
    for cli in started:  # a failed test must not leave a run behind
        cli.kill()
        for pid in cli.pids().values():
            if alive(pid):
                os.kill(pid, signal.SIGKILL)


# ----------------------------------------------------------------------------------------------
# rows 1-7 and 15: wrong messages, all sent into one run


def header(cls, stream: str, frame: int, seq: int = 0, source: str = "intruder") -> codecs.Header:
    return codecs.Header(cls.SCHEMA, cls.VERSION, stream, frame, time.time_ns(), seq, source, cls.FRAME_ID or "none")


def boxes(n: int, size: float = 2.0) -> np.ndarray:
    b = np.tile([20.0, 0.0, 0.0, 4.0, 1.8, 1.5, 0.0], (n, 1))
    b[:, 3] = size
    return b


def a_detections(stream: str, frame: int, n: int = 2, size: float = 2.0, seq: int = 0) -> bytes:
    """Detections in the name of the source they are sent as (`pointrcnn`), so that only the fault
    the test puts in them is wrong."""
    return codecs.encode(
        codecs.Detections(
            header(codecs.Detections, stream, frame, seq, source="pointrcnn"), boxes(n, size), np.ones(n), ["Car"] * n
        )
    )


def a_groundtruth(stream: str, frame: int) -> bytes:
    return codecs.encode(
        codecs.GroundTruth(
            header(codecs.GroundTruth, stream, frame, source="detector_replay"),
            ids=np.array([7]),
            boxes=boxes(1),
            classes=["Car"],
            truncation=np.zeros(1),
            occlusion=np.zeros(1),
            alpha=np.zeros(1),
            bbox2d=np.array([[100.0, 100.0, 200.0, 200.0]]),
            dontcare_bbox2d=np.zeros((0, 4)),
        )
    )


def a_tracks_without_2d_boxes(stream: str, frame: int) -> bytes:
    return codecs.encode(
        codecs.Tracks(
            header(codecs.Tracks, stream, frame, source="tracker"),
            ids=np.array([1]),
            boxes=boxes(1),
            velocities=np.zeros((1, 3)),
            scores=np.ones(1),
            classes=["Car"],
            hits=np.ones(1, np.int64),
            time_since_update=np.zeros(1, np.int64),
        )
    )


INTRUSIONS = {}  # row -> what was sent (filled by the injection)


def intrude(endpoint: str) -> None:
    """Everything of rows 1-7 and 15, from one client session."""
    session = bus.open_client(endpoint)

    def put(key, payload):  # reliably: a large payload sent with DROP may not arrive at all
        session.put(key, payload, congestion_control=bus.delivery_options(True)["congestion_control"])

    # 1: payloads that are not msgpack on keys the nodes and `mot3d run` itself read
    junk = b"\xc1\xc1 not msgpack"
    for key in (
        "mot/0017/tracks",
        f"{bus.HEALTH_PREFIX}/intruder",
        f"{bus.METRICS_PREFIX}/evaluator",
        "mot/0017/pose/x",
    ):
        put(key, junk)
    INTRUSIONS[1] = 4
    # 2: well-formed tracks without bbox2d / alpha, and ground truth, for a stream nobody announced
    put(bus.tracks_key("zzzz"), a_tracks_without_2d_boxes("zzzz", 0))
    put(bus.groundtruth_key("zzzz"), a_groundtruth("zzzz", 0))
    # 3: two detections of length 0 (the tracker divided by zero)
    put(bus.detections_key("0017", "pointrcnn"), a_detections("0017", 120, size=0.0))
    # 4: a valid frame 100000 of a stream of 145 (detections and ground truth)
    put(bus.detections_key("0017", "pointrcnn"), a_detections("0017", 100_000))
    put(bus.groundtruth_key("0017"), a_groundtruth("0017", 100_000))
    # 5: a false end of stream in the replay's name
    eos = codecs.EndOfStream(header(codecs.EndOfStream, "0017", -1, source="detector_replay"), 10, ["0017"])
    put(bus.eos_key("0017", "detector_replay"), codecs.encode(eos))
    # 6: another stream's id on a 0017 key, with absurd sequence numbers
    for seq in (0, 10**9, 2**62):
        put(bus.detections_key("0017", "pointrcnn"), a_detections("9999", 50, seq=seq))
    # 7: 110 MiB of junk (the recorder), and detections over their size cap (the tracker)
    put("mot/zzzz/junk", bytes(110 << 20))
    put(bus.detections_key("0017", "pointrcnn"), a_detections("0017", 121, n=150_000))
    # 15: a switch to a detector that published nothing
    try:
        control.request_switch(session, "tracker", "nonexistent")
    except RuntimeError as exc:
        INTRUSIONS[15] = str(exc)
    for _ in session.get(f"{bus.FLUSH_PREFIX}/intruder", timeout=60):  # behind the data: all of it went out
        pass
    session.close()


@pytest.fixture(scope="module")
def intruded(kitti_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("intruded")

    def on_start(launcher, collector):
        wait_tracks(collector, 30)
        intrude(launcher.endpoint)

    result, summary = run_in_process(kitti_root, out, on_start)
    return result, summary, out


def test_row01_not_msgpack_on_tracks_health_metrics_poses_is_rejected_and_the_run_completes(intruded, clean):
    result, summary, out = intruded
    assert summary.verdict["complete"], summary.verdict
    assert_identical(out, clean)
    assert final_health(result, "evaluator").rejected["not_msgpack"] == 1  # on mot/0017/tracks
    assert summary.collector_rejected["not_msgpack"] == 3  # mot3d run's collector: tracks, metrics, health
    assert result.collector.poses() == [] and result.collector.rejected["not_msgpack"] == INTRUSIONS[1]  # + poses


def test_row02_tracks_and_ground_truth_of_a_stream_nobody_announced_are_rejected(intruded, clean):
    result, summary, out = intruded
    assert_identical(out, clean)
    assert final_health(result, "evaluator").rejected["unknown_stream"] == 2
    assert "zzzz" not in json.loads((out / "run.json").read_text())["frames_evaluated"]


def test_row03_boxes_of_length_zero_are_rejected(intruded, clean):
    result, summary, out = intruded
    assert_identical(out, clean)
    tracker = final_health(result, "tracker")
    assert tracker.rejected["bad_size"] == 1 and tracker.restarts == 0
    assert result.launcher.children["tracker"].restarts == 0


def test_row04_a_frame_far_beyond_the_announced_range_is_rejected(intruded, clean):
    result, summary, out = intruded
    assert_identical(out, clean)
    assert final_health(result, "tracker").rejected["frame_out_of_range"] == 1
    assert final_health(result, "evaluator").rejected["frame_out_of_range"] == 1
    log = (out / "logs" / "evaluator.log").read_text()
    assert len(log.splitlines()) < 50  # no line per skipped frame


def test_row05_a_false_end_of_stream_is_rejected(intruded, clean):
    result, summary, out = intruded
    assert_identical(out, clean)
    assert final_health(result, "tracker").rejected["end_mismatch"] == 1
    assert final_health(result, "evaluator").rejected["end_mismatch"] == 1


def test_row06_a_header_stream_other_than_the_key_s_is_rejected_and_no_gap_counted(intruded, clean):
    result, summary, out = intruded
    assert_identical(out, clean)
    tracker = final_health(result, "tracker")
    assert tracker.rejected["key_mismatch"] == 3
    assert tracker.gaps == {} and tracker.publisher_resets == {}
    assert "9999" not in json.loads((out / "run.json").read_text())["frames_evaluated"]


def test_row07_payloads_over_the_size_caps_are_refused_before_unpacking(intruded, clean):
    result, summary, out = intruded
    assert_identical(out, clean)
    assert final_health(result, "tracker").rejected["too_large"] == 1
    recorder = final_health(result, "recorder")
    assert recorder.rejected["too_large"] == 1 and "disk_full" not in recorder.extra
    assert (out / "recording.mcap").stat().st_size < 50 << 20
    assert result.launcher.children["recorder"].exit_code == 0


def test_row15_a_switch_to_a_source_that_published_nothing_is_refused(intruded, clean):
    result, summary, out = intruded
    assert_identical(out, clean)
    assert "nonexistent" in INTRUSIONS[15] and "published nothing" in INTRUSIONS[15]
    assert final_health(result, "tracker").rejected["unknown_source"] == 1


def test_rejections_are_logged_once_per_reason_per_second(intruded):
    result, summary, out = intruded
    lines = (out / "logs" / "tracker.log").read_text().splitlines()
    rejected = [line for line in lines if "rejected a message" in line]
    assert 1 <= len(rejected) <= sum(final_health(result, "tracker").rejected.values())
    key_mismatch = [line for line in rejected if "key_mismatch" in line]
    assert len(key_mismatch) == 1  # three sent within a second: one line ...
    assert "more like it" in "".join(lines) or len(key_mismatch) == 1


# ----------------------------------------------------------------------------------------------
# rows 8, 9: a node stopped (SIGSTOP) for 15 s


@pytest.fixture(scope="module")
def stopped(kitti_root, tmp_path_factory):
    """Every node stopped (SIGSTOP) for 15 s and resumed, in two rounds: first the three consumers
    at once (the tracker, the evaluator, the recorder: the replay's BLOCK publications wait on
    them, longer than zenoh's default 5 s), then the replay alone (silent for longer than zenoh's
    default lease of 10 s)."""
    out = tmp_path_factory.mktemp("stopped")

    def stop(pids) -> None:
        for pid in pids:
            os.kill(pid, signal.SIGSTOP)
        time.sleep(STOP_S)
        for pid in pids:
            os.kill(pid, signal.SIGCONT)

    def on_start(launcher, collector):
        wait_tracks(collector, 40)
        stop([launcher.pid("tracker"), launcher.pid("evaluator"), launcher.pid("recorder")])
        wait_tracks(collector, 150)  # the second stream is under way
        stop([launcher.pid("detector_replay")])

    start = time.monotonic()
    result, summary = run_in_process(kitti_root, out, on_start, rate=50.0)
    return result, summary, out, time.monotonic() - start


def test_row08_a_tracker_stopped_for_15_s_loses_nothing(stopped, clean):
    result, summary, out, seconds = stopped
    assert seconds > 2 * STOP_S
    assert summary.verdict["complete"], summary.verdict
    assert_identical(out, clean)
    tracker = final_health(result, "tracker")
    assert tracker.gaps == {} and tracker.received["mot3d.detections"] == sum(FRAMES.values())
    assert result.launcher.children["tracker"].restarts == 0


def test_row09_an_evaluator_stopped_for_15_s_sees_every_end_of_stream(stopped, clean):
    result, summary, out, _ = stopped
    assert_identical(out, clean)
    evaluator = final_health(result, "evaluator")
    assert evaluator.gaps == {} and "end_timeouts" not in evaluator.extra
    # the replay's ends (and the tracker's, unless the evaluator had every frame before)
    assert evaluator.received["mot3d.end_of_stream"] >= len(SEQS)


def test_a_stopped_recorder_or_replay_loses_nothing_either(stopped):
    result, summary, out, _ = stopped
    recorder = final_health(result, "recorder")
    assert recorder.gaps == {} and "disk_full" not in recorder.extra
    assert final_health(result, "detector_replay").published["mot3d.detections"] == sum(FRAMES.values())
    assert recorder.received["mot3d.detections"] == sum(FRAMES.values())
    assert set(summary.launcher.restarts.values()) == {0}


# ----------------------------------------------------------------------------------------------
# row 13: the evaluator, then the tracker, SIGKILLed mid-run


def test_row13_killed_evaluator_and_tracker_recover_identical_results(kitti_root, tmp_path, clean):
    def on_start(launcher, collector):
        wait_tracks(collector, 30)
        os.kill(launcher.pid("evaluator"), signal.SIGKILL)
        deadline = time.monotonic() + 60
        while launcher.children["evaluator"].restarts < 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        wait_tracks(collector, 190)  # in the second stream
        os.kill(launcher.pid("tracker"), signal.SIGKILL)

    result, summary = run_in_process(kitti_root, tmp_path, on_start, rate=50.0)
    assert result.launcher.children["evaluator"].restarts == 1
    assert result.launcher.children["tracker"].restarts == 1
    assert summary.verdict["complete"], summary.verdict
    assert_identical(tmp_path, clean)
    tracker, evaluator = final_health(result, "tracker"), final_health(result, "evaluator")
    assert tracker.extra["streams_restored"] == 2  # 0017 (ended) and 0003 (mid-way)
    assert evaluator.extra["recovered_messages"] >= 2 * 30  # ground truth and tracks from the caches
    assert any("restarted 1 time(s)" in note for note in summary.verdict["notes"])


# ----------------------------------------------------------------------------------------------
# rows 10, 11, 12, 14: reported, non-zero, nothing left behind


def assert_no_result_claims_completeness(out: Path) -> None:
    """No stale or half-written result: whatever result file is in OUT is this run's, and says
    the run is incomplete."""
    assert not (out / ".partial").exists() or not (out / "run.json").exists()
    if (out / "metrics.json").exists():
        assert json.loads((out / "metrics.json").read_text())["verdict"]["complete"] is False
    for leftover in out.rglob(".*.txt.*"):  # the temporary files of atomic writes
        raise AssertionError(f"half-written: {leftover}")


@pytest.fixture
def small_disk(tmp_path):
    mount = tmp_path / "full"
    mount.mkdir()
    try:
        subprocess.run(
            ["mount", "-t", "tmpfs", "-o", "size=600k", "tmpfs", str(mount)], check=True, capture_output=True
        )
    except (OSError, subprocess.CalledProcessError) as exc:
        pytest.skip(f"cannot mount a small tmpfs here ({exc})")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


def test_row10_a_full_disk_is_reported_and_nothing_hangs(kitti_root, small_disk, cli_runs):
    out = small_disk / "out"
    cli = Cli(kitti_root, out)
    cli_runs.append(cli)
    code, output = cli.finish(timeout=120)
    assert code == 3, output
    assert "disk_full" in output, output
    assert_all_gone(cli.pids().values())
    assert_no_result_claims_completeness(out)
    verdict = json.loads((out / "run.json").read_text())["verdict"]  # room was made for it
    full = [p["detail"] for p in verdict["problems"] if p["kind"] == "disk_full"]
    assert any("recorder" in detail for detail in full), verdict


def test_row11_a_sigkilled_mot3d_run_leaves_no_process_behind(kitti_root, tmp_path, cli_runs):
    cli = Cli(kitti_root, tmp_path / "out")
    cli_runs.append(cli)
    cli.wait_tracks(40)
    pids = cli.pids()
    assert {"tracker", "evaluator", "detector_replay", "recorder"} <= set(pids)
    cli.proc.kill()
    cli.proc.wait()
    assert_all_gone(pids.values(), timeout=bus.STOP_GRACE_S + 10)
    out = tmp_path / "out"
    assert not (out / "run.json").exists() and not (out / "metrics.json").exists()  # only .partial/ says it began


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT], ids=["row12-SIGTERM", "row14-SIGINT"])
def test_row12_row14_a_signal_to_mot3d_run_stops_it_and_the_verdict_says_so(kitti_root, tmp_path, cli_runs, signum):
    out = tmp_path / "out"
    cli = Cli(kitti_root, out)
    cli_runs.append(cli)
    cli.wait_tracks(40)
    pids = cli.pids()
    cli.proc.send_signal(signum)
    code, output = cli.finish(timeout=60)
    assert code == 128 + signum, output
    assert_all_gone(pids.values())
    verdict = json.loads((out / "run.json").read_text())["verdict"]
    assert not verdict["complete"]
    (interrupted,) = [p for p in verdict["problems"] if p["kind"] == "interrupted"]
    assert signal.Signals(signum).name in interrupted["detail"]
    assert_no_result_claims_completeness(out)


@pytest.mark.parametrize("victim", ["detector_replay", "recorder"])
def test_row14_a_killed_replay_or_recorder_ends_the_run_reported_without_stale_outputs(
    kitti_root, tmp_path, cli_runs, victim
):
    out = tmp_path / "out"
    (out / "data_0").mkdir(parents=True)  # an earlier, complete run's outputs in the same OUT
    (out / "data_0" / "0003.txt").write_text("0 1 Car 0 0 0 0 0 0 0 1 1 1 0 0 0 0 9\n")
    (out / "metrics.json").write_text(json.dumps({"verdict": {"complete": True, "problems": []}, "car": {}}))
    (out / "run.json").write_text("{}")
    cli = Cli(kitti_root, out)
    cli_runs.append(cli)
    cli.wait_tracks(40)
    pids = cli.pids()
    os.kill(pids[victim], signal.SIGKILL)
    code, output = cli.finish(timeout=60)
    assert code == 3, output
    assert_all_gone(pids.values())
    verdict = json.loads((out / "run.json").read_text())["verdict"]
    failed = [p for p in verdict["problems"] if p["kind"] == "node_failed"]
    assert failed and victim in failed[0]["detail"]
    assert_no_result_claims_completeness(out)
    assert "0 1 Car 0 0 0 0 0 0 0 1 1 1 0 0 0 0 9" not in (out / "data_0" / "0003.txt").read_text()


# ----------------------------------------------------------------------------------------------
# the watchdog of the launcher (no progress for stall_timeout_s)


def test_a_run_that_makes_no_progress_is_stopped_with_a_report(kitti_root, tmp_path):
    """The evaluator stopped for good: after the stall timeout the launch ends, reported."""
    stopped = []

    def on_start(launcher, collector):
        wait_tracks(collector, 20)
        pid = launcher.pid("evaluator")
        os.kill(pid, signal.SIGSTOP)
        stopped.append(pid)

    try:
        result, summary = run_in_process(kitti_root, tmp_path, on_start, stall_timeout_s=4.0)
    finally:
        for pid in stopped:
            if alive(pid):
                os.kill(pid, signal.SIGCONT)
    assert result.exit_code == 1
    (stall,) = [p for p in summary.verdict["problems"] if p["kind"] == "stalled"]
    assert "evaluator" in stall["detail"] and "stopped" in stall["detail"]
    assert_all_gone(result.launcher.pids().values())


def test_a_node_closes_while_zenoh_waits_on_its_full_inbox():
    """A node that closes while zenoh waits on its full inbox (a reliable subscription) closes."""
    endpoint = bus.free_endpoint()
    hub = bus.open_hub(endpoint)
    consumer = bus.BusNode("consumer", endpoint, inbox_size=2)
    consumer.subscribe("mot/*/detections/*", codecs.Detections)
    producer = bus.BusNode("producer", endpoint)
    producer.wait_for(["consumer"], timeout=10)

    def produce():
        for f in range(20):
            producer.publish(bus.detections_key("0000", "p"), codecs.decode(codecs.Detections, a_detections("0000", f)))

    thread = threading.Thread(target=produce, daemon=True)
    thread.start()
    time.sleep(1.0)  # the inbox is full, zenoh's thread waits in our callback
    closing = threading.Thread(target=consumer.close)
    closing.start()
    closing.join(timeout=10)
    assert not closing.is_alive()
    thread.join(timeout=10)
    producer.close()
    hub.close()
