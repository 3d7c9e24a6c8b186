"""The live Foxglove view and the Foxglove-native recordings, on the synthetic scenario with point clouds.

`mot3d run --viewer PORT` is started as a user starts it, and two WebSocket clients of our own
(the `websockets` package, subprotocol foxglove.sdk.v1) connect: one reads and decodes everything
with the schemas the server advertises, the other subscribes to every channel and, once a point
cloud reached it, never reads again. The same run without a viewer is the baseline: a stalled
client must not change the tracks, the metrics, the sequence numbers or the pace. The run's
recording is then exported to a Foxglove-native MCAP file, and every message of it decoded with
the schema its channel names."""

from __future__ import annotations

import asyncio
import base64
import json
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from foxglove_support import decode, entity_metadata, yaw_of

from pipeline import codecs
from pipeline.mcap_io import Recording, summarize

pytestmark = pytest.mark.pipeline
REPO = Path(__file__).resolve().parents[1]
FRAMES = 20
RATE = 10.0  # the sensor's rate: the live view's use
SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01  # opcode of a binary message frame: u8 opcode, u32 subscription id, u64 log time, payload
UNKNOWN_CHANNEL = "Unknown channel ID: "  # foxglove-sdk's status refusing a subscription (FoxgloveClient)
RESUBSCRIBE_LIMIT, RESUBSCRIBE_AFTER_S = 5, 0.1  # FoxgloveClient: the server registers the channel soon after


def mot3d(*args, timeout=150):
    return subprocess.run(
        [sys.executable, "-m", "mot3d.cli", *map(str, args)], cwd=REPO, capture_output=True, text=True, timeout=timeout
    )


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class FoxgloveClient(threading.Thread):
    """A Foxglove WebSocket client: subscribes to every channel as it is advertised and keeps the
    binary messages (topic, log time, payload). `stall=True`: once a point cloud reached it (its
    subscription took) it stops reading (websockets then stops reading the socket: max_queue=1)
    until released.

    foxglove-sdk 0.30.3 queues a channel's advertisement before it registers the channel for the
    client (ConnectedClient::advertise_channels), so a subscription sent the moment the
    advertisement arrives is sometimes refused with the status "Unknown channel ID: N" (measured:
    6 of 300 such subscriptions; in this module's run, once 6 refusals in a row within 2 ms); the
    channel then never reaches the client. On that status the client subscribes again
    RESUBSCRIBE_AFTER_S later, at most RESUBSCRIBE_LIMIT times per channel, and fails if still
    refused."""

    def __init__(self, port: int, stall: bool = False, timeout: float = 90.0):
        super().__init__(daemon=True)
        self.port, self.stall, self.timeout = port, stall, timeout
        self.server_info = None
        self.channels: dict[int, dict] = {}
        self.messages: list[tuple[str, int, bytes]] = []
        self.refused: Counter[int] = Counter()  # refused subscriptions per channel id
        self.stalled = threading.Event()
        self.release = threading.Event()
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            asyncio.run(self._main())
        except BaseException as exc:  # reported by the test
            self.error = exc

    async def _main(self) -> None:
        import websockets

        deadline = time.monotonic() + self.timeout
        while True:
            try:
                ws = await websockets.connect(
                    f"ws://127.0.0.1:{self.port}", subprotocols=[SUBPROTOCOL], max_size=None, max_queue=1
                )
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                await asyncio.sleep(0.05)
        assert ws.subprotocol == SUBPROTOCOL
        try:
            while time.monotonic() < deadline:
                try:
                    frame = await asyncio.wait_for(ws.recv(), timeout=deadline - time.monotonic())
                except websockets.ConnectionClosed:
                    return
                if isinstance(frame, str):
                    await self._control(ws, json.loads(frame))
                elif frame[0] == MESSAGE_DATA:
                    sub = int.from_bytes(frame[1:5], "little")
                    self.messages.append(
                        (self.channels[sub]["topic"], int.from_bytes(frame[5:13], "little"), frame[13:])
                    )
                if self.stall and self.messages and self.messages[-1][0] == "/0000/points":
                    self.stalled.set()
                    while not self.release.is_set() and time.monotonic() < deadline:
                        await asyncio.sleep(0.05)
                    return
        finally:
            await ws.close()

    async def _control(self, ws, message: dict) -> None:
        if message["op"] == "serverInfo":
            self.server_info = message
        elif message["op"] == "advertise":
            new = [c for c in message["channels"] if c["id"] not in self.channels]
            self.channels.update({c["id"]: c for c in new})
            await self._subscribe(ws, [c["id"] for c in new])
        elif message["op"] == "status" and message["message"].startswith(UNKNOWN_CHANNEL):
            channel_id = int(message["message"][len(UNKNOWN_CHANNEL) :])
            self.refused[channel_id] += 1
            if self.refused[channel_id] > RESUBSCRIBE_LIMIT:
                raise RuntimeError(f"the server refused {RESUBSCRIBE_LIMIT + 1} subscriptions to channel {channel_id}")
            await asyncio.sleep(RESUBSCRIBE_AFTER_S)
            await self._subscribe(ws, [channel_id])

    async def _subscribe(self, ws, channel_ids: list[int]) -> None:
        subscriptions = [{"id": i, "channelId": i} for i in channel_ids]  # subscription id = channel id
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))

    def decoded(self, topic: str) -> list:
        channel = next(c for c in self.channels.values() if c["topic"] == topic)
        schema = channel["schema"]
        schema_bytes = base64.b64decode(schema) if channel["schemaEncoding"] == "protobuf" else schema.encode()
        return [
            decode(channel["encoding"], channel["schemaName"], channel["schemaEncoding"], schema_bytes, data)
            for t, _, data in self.messages
            if t == topic
        ]


@pytest.fixture(scope="module")
def scenario(tmp_path_factory) -> Path:
    data = tmp_path_factory.mktemp("viewer") / "data"
    done = mot3d("synth", "--out", data, "--frames", FRAMES, "--lidar")
    assert done.returncode == 0, done.stdout + done.stderr
    return data


def run_pipeline(data: Path, out: Path, *extra):
    done = mot3d("run", "--data", data, "--ego", "orbslam3", "--rate", RATE, "--out", out, "--quiet", *extra)
    assert done.returncode == 0, done.stdout + done.stderr
    return done


@pytest.fixture(scope="module")
def viewed(scenario, tmp_path_factory):
    """The run with the viewer, a reading client and a stalled one (and the recorder's Foxglove copy)."""
    out = tmp_path_factory.mktemp("viewed")
    port = free_port()
    reader, staller = FoxgloveClient(port), FoxgloveClient(port, stall=True)
    reader.start()
    staller.start()
    done = run_pipeline(scenario, out, "--viewer", port, "--foxglove", out / "foxglove.mcap")
    assert f"ws://127.0.0.1:{port}" in done.stdout
    stalled = staller.stalled.is_set()
    staller.release.set()
    for client in (reader, staller):
        client.join(timeout=30)
        assert not client.is_alive() and client.error is None, client.error
    return out, reader, staller, stalled


@pytest.fixture(scope="module")
def baseline(scenario, tmp_path_factory):
    out = tmp_path_factory.mktemp("baseline")
    run_pipeline(scenario, out)
    return out


def bus_tracks(recording: Path) -> dict[int, codecs.Tracks]:
    return {
        t.header.frame: t
        for t in (
            codecs.decode(codecs.Tracks, m.data)
            for m in Recording(recording).messages()
            if m.topic == "mot/0000/tracks"
        )
    }


def test_the_live_view_serves_the_scene_and_its_tracks_match_the_bus(viewed):
    out, reader, _, _ = viewed
    assert reader.server_info["name"] == "mot3d"
    schemas = {c["topic"]: (c["encoding"], c["schemaName"]) for c in reader.channels.values()}
    assert schemas["/0000/points"] == ("protobuf", "foxglove.PointCloud")
    for topic in ("/0000/tracks", "/0000/groundtruth", "/0000/detections/pointrcnn"):
        assert schemas[topic] == ("protobuf", "foxglove.SceneUpdate")
    assert schemas["/0000/tf"] == ("protobuf", "foxglove.FrameTransform")
    assert schemas["/metrics/evaluator"][0] == "json" and schemas["/health"][0] == "json"

    on_bus = bus_tracks(out / "recording.mcap")
    compared = 0
    for update in reader.decoded("/0000/tracks"):
        boxes = [e for e in update.entities if e.id.startswith("track/")]
        if not boxes:
            continue
        (frame,) = {int(entity_metadata(e)["frame"]) for e in boxes}
        tracks = on_bus[frame]
        by_id = {int(e.id.split("/")[1]): e.cubes[0] for e in boxes}
        assert sorted(by_id) == sorted(tracks.ids.tolist()), frame
        for track_id, box in zip(tracks.ids.tolist(), tracks.boxes):
            cube = by_id[track_id]
            p, s = cube.pose.position, cube.size
            assert np.allclose([p.x, p.y, p.z, s.x, s.y, s.z], box[:6], rtol=0, atol=1e-9)
            assert np.isclose(np.cos(yaw_of(cube.pose.orientation) - box[6]), 1.0)
        compared += 1
    assert compared >= FRAMES - 10, compared  # measured: 18 of 20 (the first frames go before the channel is seen)

    clouds = reader.decoded("/0000/points")
    assert clouds and all(c.point_stride == 16 and len(c.data) % 16 == 0 and len(c.data) > 100_000 * 16 for c in clouds)
    metrics = reader.decoded("/metrics/evaluator")
    assert metrics and {"car", "pedestrian", "cyclist"} <= set(metrics[-1])
    assert any(r["node"] == "tracker" for r in reader.decoded("/health")[-1]["nodes"])


def tracks_rate(recording: Path) -> float:
    """Tracks messages per second, from the recorder's receive times."""
    times = sorted(m.log_time for m in Recording(recording).messages() if m.topic == "mot/0000/tracks")
    return (len(times) - 1) / ((times[-1] - times[0]) / 1e9)


def test_a_stalled_client_does_not_change_the_pipeline(viewed, baseline):
    out, reader, staller, stalled = viewed
    assert stalled and len(staller.messages) < len(reader.messages) / 4  # it really stopped reading
    assert (out / "data_0" / "0000.txt").read_text() == (baseline / "data_0" / "0000.txt").read_text()
    assert json.loads((out / "metrics.json").read_text()) == json.loads((baseline / "metrics.json").read_text())
    for run in (out, baseline):
        summary = json.loads((run / "run.json").read_text())
        assert summary["gaps"] == {} and summary["frames_without_tracks"] == {"0000": 0}
        assert set(summary["observer_gaps"]) <= {"viewer"}  # best effort: what it missed is its own
        assert all(p.complete for p in summarize(run / "recording.mcap").publishers.values())
    health = {h["node"]: h for h in json.loads((out / "health.json").read_text())}
    assert health["viewer"]["extra"]["foxglove_messages"] > 0
    with_viewer, without = tracks_rate(out / "recording.mcap"), tracks_rate(baseline / "recording.mcap")
    print(f"tracks/s with a stalled viewer client {with_viewer:.2f}, without a viewer {without:.2f}")
    assert abs(with_viewer / without - 1.0) <= 0.10  # measured: 9.98 vs 10.06, 9.92 vs 9.97


def foxglove_messages(path: Path):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            yield (
                channel.topic,
                decode(channel.message_encoding, schema.name, schema.encoding, schema.data, message.data),
            )


def test_export_foxglove_decodes_with_its_schemas_and_keeps_every_frame(viewed, tmp_path):
    out = viewed[0]
    target = tmp_path / "export.mcap"
    done = mot3d("record", "--export-foxglove", out / "recording.mcap", target)
    assert done.returncode == 0, done.stdout + done.stderr
    exported = list(foxglove_messages(target))  # every message decodes with the schema its channel names
    counts = Counter(topic for topic, _ in exported)
    source = {t: c.messages for t, c in summarize(out / "recording.mcap").channels.items()}
    for kind in ("points", "tracks", "groundtruth", "detections/pointrcnn"):
        assert counts[f"/0000/{kind}"] == source[f"mot/0000/{kind}"] == FRAMES, kind
    assert counts["/0000/tf"] == source["mot/0000/pose/orbslam3"] + source["mot/0000/points"] == 2 * FRAMES
    assert counts["/metrics/evaluator"] == source["mot/@metrics/evaluator"]
    for node in ("detector_replay", "tracker", "evaluator", "recorder", "viewer"):
        assert counts[f"/health/{node}"] == source[f"mot/@health/{node}"], node
    transforms = {(m.parent_frame_id, m.child_frame_id) for t, m in exported if t == "/0000/tf"}
    assert transforms == {("0000/world", "0000/ego"), ("0000/ego", "0000/velodyne")}

    # the recorder's --foxglove copy is the same conversion
    copy = [(t, m) for t, m in foxglove_messages(out / "foxglove.mcap")]
    assert [t for t, _ in copy] == [t for t, _ in exported] and copy == exported

    # the layout shipped in the repository names these channels
    layout = json.loads((REPO / "launch" / "foxglove_layout.json").read_text())
    panels = layout["configById"]
    referenced = set(panels["3D!mot3d"]["topics"]) | {panels["Table!health"]["topicPath"].split(".")[0]}
    for plot in ("Plot!samota", "Plot!mota"):
        referenced |= {p["value"].split(".")[0] for p in panels[plot]["paths"]}
    assert referenced <= set(counts), referenced - set(counts)
    assert panels["3D!mot3d"]["followTf"] in {frame for pair in transforms for frame in pair}
