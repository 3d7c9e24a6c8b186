"""The open contract: the example detector written from schemas/ alone, run against the real
tracker and evaluator, tracks exactly as `mot3d track` does and passes `mot3d conformance`; and
each rule of the contract has a check that fails on a publisher breaking it (tests/broken_detector.py)."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest
from broken_detector import messages

from mot3d import conformance
from mot3d.cli import main as mot3d

REPO = Path(__file__).resolve().parents[1]
SEQS = ["0000", "0007"]  # 0007 has 7 frames without any detection
FRAMES = {"0000": 154, "0007": 800}
CATEGORIES = ["Car", "Pedestrian", "Cyclist"]


def observed(kitti_root, broken: str) -> conformance.Observed:
    return conformance.Observed(
        detector="pointrcnn",
        messages=messages(kitti_root, SEQS, "pointrcnn", broken),
        categories=CATEGORIES,
        evaluated=True,
        groundtruth_frames=FRAMES,
    )


def failed(results) -> set[str]:
    return {r.rule for r in results if r.passed is False}


def test_the_example_detectors_messages_pass_every_rule_that_applies_without_processes(kitti_root):
    results = conformance.check(observed(kitti_root, "none"))
    assert failed(results) == set()
    assert {r.rule for r in results if r.passed is None} == {"tracker", "tracks"}  # no tracker ran here
    assert (
        next(r for r in results if r.rule == "frames").detail
        == "every frame once, in order: 954 frames over 2 stream(s)"
    )


@pytest.mark.parametrize(
    "broken, rules, detail",
    [
        (
            "eos_key",
            {"eos"},
            "stream 0000: no end of stream on mot/0000/eos/pointrcnn; ends of stream seen elsewhere: ",
        ),
        ("empty_frames", {"frames", "eos"}, "stream 0007: 7 of 800 frames never published, first 256"),
        ("shared_seq", {"seq"}, "mot/0007/detections/pointrcnn: message 0 has seq 154"),
        ("stream", {"stream"}, "header.stream '0000' is not the key's '0007'"),
        ("yaw", {"yaw"}, "is outside [-pi, pi)"),
        ("bbox2d", {"bbox2d"}, "no bbox2d; the evaluation then ignores every false positive"),
    ],
)
def test_each_rule_fails_on_a_publisher_that_breaks_it(kitti_root, broken, rules, detail):
    results = conformance.check(observed(kitti_root, broken))
    assert failed(results) == rules
    assert any(detail in r.detail for r in results if r.passed is False)


def test_bbox2d_is_only_required_where_the_evaluator_needs_it(kitti_root):
    lidar_only = observed(kitti_root, "bbox2d")
    lidar_only.evaluated = False
    assert next(r for r in conformance.check(lidar_only) if r.rule == "bbox2d").passed is None


def conformance_run(tmp_path, detector_command: str, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    command = [sys.executable, "-m", "mot3d.cli", "conformance", "--detector", "pointrcnn", "--quiet"]
    command += ["--out", str(tmp_path / "out"), "--command", detector_command, *args]
    return subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=timeout)


@pytest.mark.pipeline
def test_the_python_example_tracks_as_mot3d_track_and_passes_conformance(kitti_root, tmp_path):
    seqs = ",".join(SEQS)
    example = f"{sys.executable} examples/python_detector.py --data {kitti_root} --seqs {seqs} --endpoint {{endpoint}}"
    proc = conformance_run(
        tmp_path, f"{example} --wait-for tracker,evaluator", "--data", str(kitti_root), "--seqs", seqs
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert [line.split()[:2] for line in proc.stdout.splitlines() if line[:4] in ("PASS", "FAIL", "SKIP")] == [
        ["PASS", rule] for rule in conformance.RULES
    ]
    assert mot3d(["track", "--data", str(kitti_root), "--seqs", seqs, "--out", str(tmp_path / "offline")]) == 0
    for seq in SEQS:
        streamed = (tmp_path / "out" / "data_0" / f"{seq}.txt").read_bytes()
        assert (
            streamed == (tmp_path / "offline" / "data_0" / f"{seq}.txt").read_bytes() and streamed.count(b"\n") > 2000
        )
    assert (tmp_path / "out" / "metrics.json").is_file()


@pytest.mark.pipeline
def test_an_end_of_stream_on_the_wrong_key_fails_conformance_instead_of_hanging(kitti_root, tmp_path):
    broken = f"{sys.executable} tests/broken_detector.py --break eos_key --data {kitti_root} --seqs 0017 --endpoint {{endpoint}}"
    start = time.monotonic()
    proc = conformance_run(tmp_path, broken, "--end-grace", "2")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert time.monotonic() - start < 60
    out = proc.stdout
    assert (
        "FAIL  eos      stream 0017: no end of stream on mot/0017/eos/pointrcnn; ends of stream seen elsewhere: mot/0017/eos/detector"
        in out
    )
    assert "FAIL  tracker  the tracker did not end every stream" in out
    assert "the detector left, and the tracker had not ended 2 s later" in out
    assert "PASS  frames" in out and "SKIP  bbox2d" in out


@pytest.mark.pipeline
def test_a_detector_that_skips_empty_frames_fails_and_its_tracks_differ(kitti_root, tmp_path):
    broken = f"{sys.executable} tests/broken_detector.py --break empty_frames --data {kitti_root} --seqs 0007"
    broken += " --endpoint {endpoint} --wait-for tracker,evaluator"
    proc = conformance_run(tmp_path, broken, "--data", str(kitti_root), "--seqs", "0007", "--end-grace", "2")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "FAIL  frames   stream 0007: 7 of 800 frames never published, first 256" in proc.stdout
    assert "FAIL  tracks   0007: the tracks differ from `mot3d track --detector pointrcnn`" in proc.stdout


def test_the_python_example_needs_nothing_but_zenoh_msgpack_numpy_and_what_schemas_readme_says():
    """The example is a client of the contract, not of this code base: it imports no project module,
    and every protocol word it writes (message field names, key prefixes, configuration keys) is
    in schemas/README.md."""
    import ast

    tree = ast.parse((REPO / "examples" / "python_detector.py").read_text())
    imported = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    imported |= {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    assert imported - set(sys.stdlib_module_names) == {"zenoh", "msgpack", "numpy"}
    words = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            words |= {k.value for k in node.keys if isinstance(k, ast.Constant) and isinstance(k.value, str)}
        elif isinstance(node, ast.JoinedStr):
            words |= {v.value for v in node.values if isinstance(v, ast.Constant) and v.value.startswith("mot/")}
        elif isinstance(node, ast.Constant) and node.value in ("float64", "ego", "none", "client"):
            words.add(node.value)
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value.startswith("mot3d."):
            words.add(node.value)
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "insert_json5":
            words.add(node.args[0].value)
    readme = (REPO / "schemas" / "README.md").read_text()
    assert {"header", "boxes", "bbox2d", "stamp_ns", "mot/@alive/", "connect/endpoints", "mot3d.detections"} <= words
    assert sorted(w for w in words if w not in readme) == []


def test_the_rust_example_writes_only_protocol_words_of_schemas_readme():
    import re

    source = (REPO / "examples" / "rust_detector" / "src" / "main.rs").read_text()
    words = set(re.findall(r'\bs\("([^"]+)"\)', source)) | set(re.findall(r'"(mot3d\.[a-z_]+|mot/@[a-z]+/)', source))
    assert {"header", "boxes", "bbox2d", "mot3d.detections", "mot/@alive/"} <= words
    readme = (REPO / "schemas" / "README.md").read_text()
    assert sorted(w for w in words if w not in readme) == []
    dependencies = (REPO / "examples" / "rust_detector" / "Cargo.toml").read_text().split("[dependencies]")[1]
    assert re.findall(r"^(\w+) =", dependencies.split("\n[")[0], re.M) == ["zenoh", "rmpv"]


def test_an_external_detector_run_replays_no_detections_and_waits_for_the_detector():
    from mot3d.dataset_run import RunOptions, launch_config

    options = RunOptions.for_dataset("DIR", ["0000"], external_detector="S", record="r.mcap")
    nodes = {n.name: n for n in launch_config(options).nodes}
    replay, tracker = nodes["detector_replay"].args, nodes["tracker"].args
    assert replay["detector"] == "none" and replay["wait_for"].split(",")[-1] == "S"
    assert "S" not in replay["linger_for"].split(",")  # the replay does not outstay a detector that keeps running
    assert (tracker["detector"], tracker["eos_from"]) == ("S", "S")
    assert (
        nodes["evaluator"].args["eos_from"] == "detector_replay"
    )  # the ground truth's end still comes from the replay
