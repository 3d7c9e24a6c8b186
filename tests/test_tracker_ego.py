import numpy as np

from nodes.tracker.ego import EgoPoseChain
from pipeline.bus import BusNode


def pose(x, yaw):
    T = np.eye(4)
    T[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    T[0, 3] = x
    return T


def test_reliable_poses_pass_through_as_relative_motion():
    chain = EgoPoseChain()
    truth = [pose(1.0 * k, 0.02 * k) for k in range(6)]
    out = [chain(p, True) for p in truth]
    for a, b in zip(out, truth):
        np.testing.assert_allclose(a, b, atol=1e-12)


def test_unreliable_stretch_is_bridged_at_constant_velocity_and_drift_is_not_followed():
    chain = EgoPoseChain()
    truth = [pose(1.0 * k, 0.0) for k in range(8)]
    drifted = [p.copy() for p in truth]
    for k in (3, 4):
        drifted[k][1, 3] += 5.0  # the odometry scatters while degenerate...
    for k in (5, 6, 7):
        drifted[k][1, 3] += 7.0  # ...and comes back in a shifted world
    reliable = [True, True, True, False, False, True, True, True]
    out = [chain(p, r) for p, r in zip(drifted, reliable)]
    # the chain keeps moving 1 m per frame along x, and never jumps sideways
    for k, T in enumerate(out):
        np.testing.assert_allclose(T[:3, 3], [float(k), 0.0, 0.0], atol=1e-12)
    assert chain.unreliable_frames == 2


def test_nothing_before_the_first_reliable_pose():
    chain = EgoPoseChain()
    assert chain(pose(0, 0), False) is None
    np.testing.assert_allclose(chain(pose(1, 0), True), pose(1, 0))


class StandInBus:
    """Stands in for bus.BusNode in the tracker node: keeps what is published."""

    name = "tracker"
    restarts = 0

    def __init__(self) -> None:
        self.extra: dict = {}
        self.published: dict = {}
        self.messages: list = []

    header = BusNode.header  # the real header, stamped with this stand-in's name
    count = BusNode.count

    def publish(self, key, message, reliable=True) -> None:
        self.messages.append((key, message))


def test_tracker_node_bridges_unreliable_poses_counts_and_logs_them(caplog):
    from nodes.tracker.node import TrackerNode
    from nodes.tracker.settings import TrackerNodeConfig
    from pipeline import codecs
    from pipeline.bus import Received

    bus = StandInBus()
    node = TrackerNode(TrackerNodeConfig(ego="kiss-icp", categories="Car"), bus)
    car_in_world = np.array([30.0, 2.0, 0.8, 4.0, 1.8, 1.5, 0.0])
    reliable = [True] * 4 + [False] * 3 + [True] * 3
    with caplog.at_level("INFO", logger="mot3d.tracker"):
        for frame, valid in enumerate(reliable):
            ego = pose(1.0 * frame, 0.0)
            measured = ego.copy()
            if not valid:
                measured[1, 3] += 6.0  # a degenerate odometry slides sideways...
            box = car_in_world.copy()
            box[0] -= 1.0 * frame  # the parked car, seen from the moving ego
            node.handle(
                Received("", codecs.EgoPose(bus.header(codecs.EgoPose, "0000", frame), matrix=measured, valid=valid))
            )
            detections = codecs.Detections(
                bus.header(codecs.Detections, "0000", frame), boxes=box[None], scores=np.ones(1), classes=["Car"]
            )
            node.handle(Received("mot/0000/detections/pointrcnn", detections))
    tracks = [m for key, m in bus.messages if key == "mot/0000/tracks"]
    assert len(tracks) == len(reliable)
    # one track throughout, on the detection: the sideways slide was not followed
    assert {int(i) for t in tracks[2:] for i in t.ids} == {int(tracks[2].ids[0])}
    np.testing.assert_allclose(tracks[-1].boxes[0, :2], [car_in_world[0] - 9.0, car_in_world[1]], atol=0.3)
    assert bus.extra["unreliable_poses"] == 3
    messages = [r.getMessage() for r in caplog.records]
    assert any("frame 4: ego poses (kiss-icp) unreliable" in m for m in messages)
    assert any("frame 7: ego poses (kiss-icp) reliable again" in m for m in messages)
