"""The ego_motion node: poses per scan with validity, end-of-stream forwarding, over a real hub."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from record_support import Processes, hub

from nodes.detector_replay.synth.lidar import LidarConfig, LidarSimulator
from nodes.detector_replay.synth.scene import SCENES, build_scene
from nodes.ego_motion.node import EgoMotionNode
from nodes.ego_motion.settings import EgoMotionNodeConfig
from pipeline import bus, codecs
from pipeline.bus import BusNode

ROOT = Path(__file__).resolve().parent.parent


class RecordingBus:
    """Stands in for bus.BusNode: builds headers like it and keeps what is published."""

    name = "ego_motion"

    def __init__(self) -> None:
        self.extra: dict = {}
        self.messages: list[tuple[str, codecs.Message]] = []

    header = BusNode.header  # the real header, stamped with this stand-in's name
    count = BusNode.count

    def publish(self, key, message, reliable=True) -> None:
        codecs.validate_against_schema(codecs.unpack(codecs.encode(message)))
        self.messages.append((key, message))

    def publish_prepared(self, key, prepared, stamp_ns) -> None:
        payload = bytes(prepared.stamped(stamp_ns, len(self.messages)))
        codecs.validate_against_schema(codecs.unpack(payload))
        self.messages.append((key, codecs.decode_any(payload)))


def clouds(scene_name: str, frames: int, stream: str, with_times: bool = True):
    scene = build_scene(SCENES[scene_name](duration=frames / 10.0 + 1.5), seed=0)
    simulator = LidarSimulator(scene)
    header = RecordingBus().header
    for frame in range(frames):
        scan = simulator.scan(1.0 + frame / 10.0)
        yield codecs.PointCloud(
            header(codecs.PointCloud, stream, frame, 1_000 + frame, "velodyne"),
            scan.points,
            scan.times if with_times else None,
        )


def test_node_publishes_a_pose_per_scan_and_forwards_the_end():
    recorder = RecordingBus()
    ego = EgoMotionNode(EgoMotionNodeConfig(), recorder)
    for cloud in clouds("default", 6, "0000"):
        ego.handle(bus.Received("", cloud))
    for cloud in clouds("corridor", 6, "0001"):
        ego.handle(bus.Received("", cloud))
    assert not ego.done()
    eos = codecs.EndOfStream(recorder.header(codecs.EndOfStream, "0000", -1), frames=6, streams=["0000", "0001"])
    ego.handle(bus.Received("", eos))
    assert not ego.done()
    ego.handle(
        bus.Received(
            "", codecs.EndOfStream(recorder.header(codecs.EndOfStream, "0001", -1), frames=6, streams=["0000", "0001"])
        )
    )
    assert ego.done()
    keys = [key for key, _ in recorder.messages]
    assert keys == ["mot/0000/pose/kiss-icp"] * 6 + ["mot/0001/pose/kiss-icp"] * 6 + [
        "mot/0000/eos/ego_motion",
        "mot/0001/eos/ego_motion",
    ]
    town = [m for k, m in recorder.messages if k == "mot/0000/pose/kiss-icp"]
    corridor = [m for k, m in recorder.messages if k == "mot/0001/pose/kiss-icp"]
    assert [m.header.frame for m in town] == list(range(6))
    assert [m.header.stamp_ns for m in town] == [1_000 + f for f in range(6)]  # the scan's stamp is kept
    assert np.array_equal(town[0].matrix, np.eye(4))
    assert all(m.valid for m in town) and min(m.quality for m in town) > 0.1
    assert town[-1].matrix[0, 3] > 4.0  # about 1 m per frame forward
    assert not any(m.valid for m in corridor[2:])
    assert recorder.extra["unreliable_poses"] >= 4


WARM_UP_SCRIPT = """
from nodes.ego_motion import lie
from nodes.ego_motion.node import EgoMotionNode
from nodes.ego_motion.settings import EgoMotionNodeConfig
class Subscribing:
    keys = []
    def subscribe(self, key, cls):
        self.keys.append(key)
before = len(lie._twist_fractions.signatures)
EgoMotionNode(EgoMotionNodeConfig(), Subscribing()).subscribe()
print(before, len(lie._twist_fractions.signatures), Subscribing.keys)
"""


def test_the_node_loads_its_compiled_deskew_and_registers_made_up_scans_before_it_announces():
    """subscribe(), which bus.run_node calls before announcing the node, runs the estimator on
    made-up scans (node.warm_up): in a fresh process the compiled deskew is loaded by it, not by the
    second real scan, which took 350 ms in the pipeline for it (the next ones 60-80 ms)."""
    out = subprocess.run([sys.executable, "-c", WARM_UP_SCRIPT], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.stdout.split(" ", 2)[:2] == ["0", "1"], out.stderr
    assert "['mot/*/points', 'mot/*/eos/detector_replay']" in out.stdout


def test_scans_without_times_and_out_of_order_scans():
    recorder = RecordingBus()
    ego = EgoMotionNode(EgoMotionNodeConfig(source="lidar"), recorder)
    scans = list(clouds("default", 4, "0000", with_times=False))
    for cloud in scans[:3]:
        ego.handle(bus.Received("", cloud))
    ego.handle(bus.Received("", scans[1]))  # a repeat of an earlier frame is ignored
    ego.handle(bus.Received("", scans[3]))
    frames = [m.header.frame for _, m in recorder.messages]
    assert frames == [0, 1, 2, 3]
    assert all(key == "mot/0000/pose/lidar" for key, _ in recorder.messages)
    assert recorder.messages[-1][1].matrix[0, 3] > 2.0


@pytest.mark.pipeline
def test_node_process_over_a_hub(tmp_path):
    procs = Processes(tmp_path)
    small = LidarConfig(beams=32, azimuth_steps=1000)
    scene = build_scene(SCENES["default"](duration=3.0), seed=0)
    simulator = LidarSimulator(scene, small)
    try:
        with hub() as endpoint:
            procs.node("ego_motion", "ego_motion", endpoint)
            client = bus.BusNode("detector_replay", endpoint)  # its ends of stream name it (eos/detector_replay)
            try:
                client.subscribe("mot/0000/pose/kiss-icp", codecs.EgoPose)
                client.subscribe("mot/0000/eos/ego_motion", codecs.EndOfStream)
                client.wait_for(["ego_motion"], timeout=30.0)
                for frame in range(5):
                    scan = simulator.scan(1.0 + frame / 10.0)
                    header = client.header(codecs.PointCloud, "0000", frame, frame_id="velodyne")
                    client.publish(bus.points_key("0000"), codecs.PointCloud(header, scan.points, scan.times))
                client.publish(
                    bus.eos_key("0000", "detector_replay"),
                    codecs.EndOfStream(client.header(codecs.EndOfStream, "0000", -1), frames=5, streams=["0000"]),
                )
                received = []
                deadline = time.monotonic() + 60.0
                while time.monotonic() < deadline and not any(isinstance(m, codecs.EndOfStream) for m in received):
                    got = client.receive(timeout=1.0)
                    if got is not None:
                        received.append(got.message)
            finally:
                client.close()
            procs.wait("ego_motion")
    finally:
        procs.kill_all()
    poses = [m for m in received if isinstance(m, codecs.EgoPose)]
    assert [p.header.frame for p in poses] == list(range(5))
    assert isinstance(received[-1], codecs.EndOfStream)
    assert poses[-1].matrix[0, 3] > 3.0 and all(p.valid for p in poses)
