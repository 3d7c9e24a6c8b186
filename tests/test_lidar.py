"""The simulated spinning LiDAR and the velodyne scan files."""

from __future__ import annotations

import numpy as np
import pytest

from nodes.detector_replay.synth.lidar import LidarConfig, LidarScan, LidarSimulator, box_mesh, occlusion_levels
from nodes.detector_replay.synth.motion import GRID_START, TIME_STEP, Trajectory
from nodes.detector_replay.synth.scene import SCENES, Actor, Scene, build_scene
from pipeline.errors import InputError
from pipeline.formats import velodyne
from pipeline.geometry import box_corners

SMALL = LidarConfig(beams=24, azimuth_steps=720)


def to_world(scene: Scene, scan: LidarScan, t: float) -> np.ndarray:
    poses = scene.ego_pose(t + scan.times.astype(float))
    return np.einsum("nij,nj->ni", poses[:, :3, :3], scan.points[:, :3].astype(float)) + poses[:, :3, 3]


def inside(points: np.ndarray, box: np.ndarray, margin: float) -> np.ndarray:
    """Is each point inside the box (7,) or inside its own box of boxes (N, 7), grown by margin?"""
    box = np.broadcast_to(box, (len(points), 7))
    c, s = np.cos(box[:, 6]), np.sin(box[:, 6])
    d = points - box[:, :3]
    local = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], axis=1)
    return np.all(np.abs(local) <= box[:, 3:6] / 2 + margin, axis=1)


@pytest.fixture(scope="module")
def town():
    return build_scene(SCENES["default"](duration=6.0), seed=0)


def test_full_resolution_scan_has_kitti_like_size_and_times(town):
    scan = LidarSimulator(town).scan(2.0)
    assert 100_000 < len(scan.points) < 128_000  # 64 x 2000 rays, a few miss the world
    assert scan.points.dtype == np.float32 and scan.points.shape[1] == 4
    assert scan.times.min() >= -0.05 and scan.times.max() <= 0.05
    # the sweep is clockwise from behind: facing forward (+x) at time 0, left (+y) before it
    ahead = (scan.points[:, 0] > 0) & (np.abs(scan.points[:, 1]) < 0.05 * scan.points[:, 0])
    left = (scan.points[:, 1] > 0) & (np.abs(scan.points[:, 0]) < 0.05 * scan.points[:, 1])
    assert np.abs(scan.times[ahead]).max() < 0.002
    assert np.allclose(scan.times[left], -0.025, atol=0.002)
    ranges = np.linalg.norm(scan.points[:, :3], axis=1)
    assert ranges.min() >= 1.0 and ranges.max() <= 120.0


def test_points_lie_on_the_world_seen_from_the_pose_at_their_capture_time(town):
    sim = LidarSimulator(town, SMALL)
    t = 3.0
    scan = sim.scan(t)
    world = to_world(town, scan, t)
    boxes = np.concatenate([town.static_boxes, town.actor_boxes(t)])
    on_box = np.zeros(len(world), dtype=bool)
    for box in boxes:
        grown = box.copy()
        grown[3:5] += 2 * 0.6  # actors move up to ~0.6 m in half a sweep
        on_box |= inside(world, grown, 0.1)
    low = ~on_box
    assert low.mean() > 0.3
    ground = world[low]
    # returns off every box sit on the ground mesh, to the range noise (2 cm along the ray)
    residual = ground[:, 2] - sim.ground_height(ground[:, 0], ground[:, 1])
    assert np.percentile(np.abs(residual), 99) < 0.05
    # the ego moves ~1 m during the sweep: the same points placed with the frame-time pose miss
    frame_pose = town.ego_pose(t)
    rigid = scan.points[:, :3] @ frame_pose[:3, :3].T + frame_pose[:3, 3]
    rigid_residual = rigid[low, 2] - sim.ground_height(rigid[low, 0], rigid[low, 1])
    assert np.percentile(np.abs(rigid_residual), 90) > 3 * np.percentile(np.abs(residual), 90)
    # every other return lies on some box of the scene
    high = world[on_box & (world[:, 2] > 0.3)]
    assert len(high) > 1000


def test_moving_actor_is_placed_at_its_sector_time():
    base = build_scene(SCENES["corridor"](duration=3.0), seed=0)
    # a car passing the standing ego on its left at 20 m/s, crossing the sweep sideways
    times = GRID_START + np.arange(0.0, 4.01, TIME_STEP)  # the planner's grid
    passing = Trajectory(-30.0 + 20.0 * times, np.full_like(times, 4.0), np.zeros_like(times))
    ego_x, ego_y, ego_yaw = base.ego.state(0.0)
    still = Trajectory.stationary(float(ego_x), float(ego_y), float(ego_yaw), samples=len(times))
    # the actor's path in world coordinates relative to the standing ego
    c, s = np.cos(ego_yaw), np.sin(ego_yaw)
    world_x, world_y = ego_x + c * passing.x - s * passing.y, ego_y + s * passing.x + c * passing.y
    actor = Actor(0, "Car", (4.2, 1.8, 1.5), Trajectory(world_x, world_y, np.full_like(times, ego_yaw)))
    scene = Scene(base.config, base.road, still, (actor,), ())
    t = 1.5  # the car is beside the ego (x = 0 in the ego frame)
    near_car = scene.actor_boxes(t)[0] + np.array([0.0, 0.0, 0.0, 3.0, 0.5, 0.0, 0.0])

    def car_returns(sectors):
        scan = LidarSimulator(scene, LidarConfig(beams=32, azimuth_steps=1000, sectors=sectors)).scan(t)
        world = to_world(scene, scan, t)
        on_car = inside(world, near_car, 0.0) & (world[:, 2] > 0.5)  # clear of the ground's bumps
        return world[on_car], t + scan.times[on_car].astype(float)

    hits, capture = car_returns(sectors=32)
    assert len(hits) > 500
    # the sweep passes the car 15-35 ms before the frame timestamp, while it moves 20 m/s
    assert np.ptp(capture) > 0.015
    assert inside(hits, scene.actor_box_track(0, capture), 0.1).mean() > 0.99
    # with one sector the car is placed at the frame timestamp, 0.5 m further on
    frozen, _ = car_returns(sectors=1)
    assert inside(frozen, scene.actor_boxes(t)[0], 0.1).mean() > 0.99
    heading = np.array([np.cos(ego_yaw), np.sin(ego_yaw)])
    front = np.argmax(hits[:, :2] @ heading)
    lag = 20.0 * (t - capture[front])  # how far the car drives from the capture of its front to t
    assert lag > 0.3
    assert (frozen[:, :2] @ heading).max() - hits[front, :2] @ heading == pytest.approx(lag, abs=0.06)


def test_occlusion_levels_from_ray_counts():
    base = build_scene(SCENES["corridor"](duration=1.0), seed=0)
    x0, y0, yaw = (float(v) for v in base.ego.state(0.0))
    c, s = np.cos(yaw), np.sin(yaw)

    def parked(actor_id, ahead, left):
        return Actor(
            actor_id,
            "Car",
            (4.2, 1.8, 1.5),
            Trajectory.stationary(x0 + c * ahead - s * left, y0 + s * ahead + c * left, yaw),
        )

    # 0: in plain view; 1: right behind it (hidden); 2: half hidden behind 0; 3: beyond the range
    actors = (parked(0, 12.0, 0.0), parked(1, 20.0, 0.0), parked(2, 24.0, 1.6), parked(3, 200.0, 0.0))
    still = Trajectory.stationary(x0, y0, yaw)
    scene = Scene(base.config, base.road, still, actors, ())
    scan = LidarSimulator(scene, SMALL).scan(0.5)
    levels = occlusion_levels(scan)
    # the car in plain view loses only rays grazing its bottom to the bumps of the ground
    assert scan.actor_hits[0] > 50 and scan.actor_hits[0] >= 0.85 * scan.actor_rays[0]
    assert scan.actor_rays[1] > 0 and scan.actor_hits[1] < 0.3 * scan.actor_rays[1]
    assert levels[0] == 0 and levels[1] == 2 and levels[3] == 3
    assert levels[2] in (1, 2) and 0 < scan.actor_hits[2] < scan.actor_rays[2]


def test_scans_are_deterministic_per_seed_and_time(town):
    a, b = LidarSimulator(town, SMALL, seed=3).scan(1.0), LidarSimulator(town, SMALL, seed=3).scan(1.0)
    assert np.array_equal(a.points, b.points) and np.array_equal(a.times, b.times)
    c = LidarSimulator(town, SMALL, seed=4).scan(1.0)
    assert not np.array_equal(a.points, c.points)


def test_box_mesh_is_closed_and_outward():
    box = np.array([[1.0, 2.0, 0.75, 4.0, 2.0, 1.5, 0.3]])
    vertices, triangles = box_mesh(box)
    assert np.allclose(vertices, box_corners(box).reshape(-1, 3))
    v = vertices[triangles].astype(float)
    normals = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    outward = np.einsum("ij,ij->i", normals, v.mean(axis=1) - box[0, :3])
    assert len(triangles) == 12 and np.all(outward > 0)
    # every edge is shared by exactly two triangles
    edges = np.sort(np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert np.all(counts == 2)


def test_velodyne_round_trip_and_errors(tmp_path):
    points = np.array([[1.0, 2.0, 3.0, 0.5], [-4.0, 0.0, -1.0, 0.25]], dtype=np.float32)
    times = np.array([-0.01, 0.02], dtype=np.float32)
    path = tmp_path / "velodyne" / "0000" / "000007.bin"
    velodyne.write_scan(path, points, times)
    assert path.stat().st_size == 32 and (path.parent / "000007.time.npy").is_file()
    read_points, read_times = velodyne.read_scan(path)
    assert np.array_equal(read_points, points) and np.array_equal(read_times, times)
    # without the sidecar (a KITTI download) the times come from the azimuth
    (path.parent / "000007.time.npy").unlink()
    _, azimuth_times = velodyne.read_scan(path)
    assert np.allclose(azimuth_times, [-np.arctan2(2.0, 1.0) / (2 * np.pi) * 0.1, -0.05], atol=1e-6)
    bad = tmp_path / "bad.bin"
    bad.write_bytes(b"\0" * 20)
    with pytest.raises(InputError, match="bad.bin.*multiple of 16"):
        velodyne.read_scan(bad)
    velodyne.write_scan(bad, points, times)
    np.save(tmp_path / "bad.time.npy", np.zeros(3, dtype=np.float32))
    with pytest.raises(InputError, match="bad.time.npy.*3"):
        velodyne.read_scan(bad)


def test_synth_sequence_scans_sample_the_scene_the_writer_labels(tmp_path):
    from nodes.detector_replay.synth.lidar import write_sequence_scans
    from nodes.detector_replay.synth.writer import SynthConfig, synthesize

    config = SynthConfig(frames=3)
    total = write_sequence_scans(tmp_path, config, seed=5, name="0000", config=SMALL)
    files = sorted((tmp_path / "velodyne" / "0000").iterdir())
    assert [f.name for f in files] == [
        "000000.bin",
        "000000.time.npy",
        "000001.bin",
        "000001.time.npy",
        "000002.bin",
        "000002.time.npy",
    ]
    points, times = velodyne.read_scan(files[2])
    expected = LidarSimulator(synthesize(config, seed=5).scene, SMALL, seed=5).scan(0.1)
    assert np.array_equal(points, expected.points) and np.array_equal(times, expected.times)
    assert total == sum(len(velodyne.read_scan(f)[0]) for f in files if f.suffix == ".bin")
