"""The synthetic world: road, static geometry, actors and the ego vehicle, independent of any sensor.

World frame: z up, the ground is the plane z = 0, x/y in metres. Everything here is a function of
continuous time; sensor models (camera labels, detector, pose source, a LiDAR simulator) sample it.

- `Scene.actor_boxes(t)`: every actor's box `x y z l w h yaw` (geometric centre, see
  pipeline/geometry.py) in the world frame at time t, with ids and KITTI types.
- `Scene.ego_pose(t)`: 4x4 world <- ego, ego = vehicle frame (x forward, y left, z up) at the
  LiDAR, `SceneConfig.lidar_height` above the ground.
- `Scene.static`: boxes of buildings, poles, trees, the roundabout island and parked vehicles
  (parked vehicles are also actors, with their actor id), for meshing and occlusion.

The layout is planned by `build_scene(config, seed)`: a scripted part (a pedestrian crossing in
front of the waiting ego, two pedestrians passing each other there, overtaking cars, a lead car,
a car cutting in, a parked car pulling out) plus seeded ambient traffic, parked cars and buildings. Every candidate actor
is accepted only if its footprint never overlaps the ego's or an accepted actor's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from nodes.detector_replay.synth.motion import (
    GRID_START,
    TIME_STEP,
    DrivingStyle,
    LateralProfile,
    Stop,
    Trajectory,
    constant_offset,
    follow_road,
    plan_arc,
    road_trajectory,
)
from nodes.detector_replay.synth.road import Road, RoadSegment, arc

# KITTI-like mean size (l, w, h) and spread per type, metres
TYPE_SIZES = {
    "Car": ((4.2, 1.75, 1.55), (0.35, 0.08, 0.07)),
    "Van": ((5.0, 2.0, 2.1), (0.30, 0.08, 0.12)),
    "Pedestrian": ((0.80, 0.62, 1.75), (0.10, 0.06, 0.08)),
    "Cyclist": ((1.78, 0.60, 1.73), (0.08, 0.05, 0.06)),
}

DEFAULT_ROAD = (
    RoadSegment(40.0),
    arc(20.0, -90.0),  # a 90-degree right turn
    RoadSegment(60.0),  # the crosswalk is on this straight
    arc(16.0, -40.0),  # a roundabout-like bend: bear right, round to the left, bear right out
    arc(20.0, 220.0),
    arc(16.0, -40.0),
    RoadSegment(600.0),
)


@dataclass(frozen=True)
class SceneConfig:
    """The world and its traffic. Distances in metres, speeds in m/s, times in seconds."""

    duration: float = 40.0  # seconds of scene time planned (a frame at 10 Hz needs <= duration)
    road: tuple[RoadSegment, ...] = DEFAULT_ROAD
    lane_width: float = 3.5  # two lanes per direction; the ego drives in the right one
    lidar_height: float = 1.73  # ego frame origin above the ground (KITTI's Velodyne mount)
    ego_size: tuple[float, float, float] = (4.5, 1.8, 1.6)  # l w h of the ego car, centred on the LiDAR in x/y
    ego_cruise_speed: float = 11.0
    ego_lateral_accel: float = 3.0  # m/s^2, sets the slow-down in curves
    ego_accel: float = 2.0  # m/s^2
    crosswalk_s: float = 100.0  # arc length of the pedestrian crossing where the ego waits
    ego_wait: float = 4.0  # seconds the ego stands at the crossing
    ego_stop_before_crosswalk: float = 5.5  # LiDAR to crosswalk centre when waiting (front bumper ~2.3 m ahead)
    parking_fill: float = 0.5  # chance that a parking slot on a straight holds a vehicle
    van_fraction: float = 0.12  # share of vehicles that are vans
    oncoming_gap: tuple[float, float] = (25.0, 70.0)  # spacing of oncoming cars in the fast lane
    # spacing of pedestrians on the ego's (right) and the far (left) sidewalk: the far one is only
    # in the camera's view from ~20 m on, where a LiDAR detector finds few pedestrians
    pedestrian_gap: tuple[tuple[float, float], tuple[float, float]] = ((3.0, 10.0), (6.0, 20.0))
    standing_pedestrian_fraction: float = 0.15
    group_fraction: float = 0.3  # walking pedestrians with a companion beside them
    cyclist_gap: tuple[float, float] = (25.0, 60.0)  # spacing of cyclists in each bike lane
    ambient_traffic: bool = True  # parked and moving vehicles, pedestrians and cyclists besides the scripted ones
    building_sides: tuple[int, ...] = (-1, +1)  # sides of the road with buildings (-1 right, +1 left)
    wall_side: int = 0  # +1 / -1: one unbroken wall along that side instead of buildings (0: none)
    street_furniture: bool = True  # poles and trees along the sidewalks
    building_frontage: tuple[float, float] = (8.0, 25.0)
    building_gap: tuple[float, float] = (2.0, 14.0)
    pole_spacing: float = 25.0
    tree_spacing: float = 15.0
    collision_margin: float = 0.3  # moving footprints are grown by this before the overlap test
    static_margin: float = 0.1  # the same for static objects against actors

    # cross-section, |d| from the centreline: 2 lanes, a bike lane, a parking lane, then a sidewalk
    # with street lights at its kerb, a walking band and trees at its back, then the buildings

    @property
    def bike_lane_d(self) -> float:
        return 2.0 * self.lane_width + 0.75

    @property
    def parking_d(self) -> float:
        return 2.0 * self.lane_width + 1.5 + 1.1

    @property
    def kerb_d(self) -> float:
        return 2.0 * self.lane_width + 1.5 + 2.2

    @property
    def pole_d(self) -> float:
        return self.kerb_d + 0.5

    @property
    def sidewalk(self) -> tuple[float, float]:
        """Lateral range (|d|) where pedestrians walk."""
        return self.kerb_d + 1.2, self.kerb_d + 2.5

    @property
    def tree_d(self) -> float:
        return self.kerb_d + 3.25

    @property
    def building_setback(self) -> float:
        return self.kerb_d + 4.0


def corridor_config(**overrides) -> SceneConfig:
    """A degenerate world for ego-motion tests: a straight road between one long wall (left) and
    empty space, with only the scripted road users."""
    settings = dict(
        road=(RoadSegment(1500.0),), ambient_traffic=False, building_sides=(), wall_side=+1, street_furniture=False
    )
    return SceneConfig(**{**settings, **overrides})


SCENES = {"default": SceneConfig, "corridor": corridor_config}


@dataclass(frozen=True)
class Actor:
    actor_id: int
    obj_type: str  # KITTI label type: Car, Van, Pedestrian, Cyclist
    size: tuple[float, float, float]  # l w h
    trajectory: Trajectory
    parked: bool = False
    role: str = "ambient"  # what the scenario uses it for, e.g. "crossing", "overtaking"


@dataclass(frozen=True)
class StaticPrimitive:
    """An upright box of static geometry in the world frame (`x y z l w h yaw`, geometric centre)."""

    kind: str  # building, wall, pole, tree_trunk, tree_crown, island, parked_vehicle
    box: tuple[float, float, float, float, float, float, float]
    actor_id: int = -1  # the actor for parked vehicles


@dataclass
class Scene:
    config: SceneConfig
    road: Road
    ego: Trajectory
    actors: tuple[Actor, ...]
    static: tuple[StaticPrimitive, ...]
    ground_z: float = 0.0

    def __post_init__(self) -> None:
        self.actor_ids = np.array([a.actor_id for a in self.actors], dtype=np.int64)
        self.actor_types = np.array([a.obj_type for a in self.actors], dtype=object)
        self.actor_sizes = np.array([a.size for a in self.actors], dtype=float).reshape(-1, 3)
        self.static_boxes = np.array([p.box for p in self.static], dtype=float).reshape(-1, 7)
        self.static_kinds = np.array([p.kind for p in self.static], dtype=object)
        # all actors' (x, y, yaw) grids side by side (stationary ones repeated), to evaluate all at once
        samples = max([len(a.trajectory.x) for a in self.actors], default=2)

        def column(trajectory: Trajectory, key: str) -> np.ndarray:
            values = getattr(trajectory, key)
            return values if len(values) == samples else np.full(samples, values[0])

        self._stacked = Trajectory(
            *(
                np.stack([column(a.trajectory, k) for a in self.actors], axis=1)
                if self.actors
                else np.zeros((samples, 0))
                for k in ("x", "y", "yaw")
            )
        )

    def actor_boxes(self, t: float) -> np.ndarray:
        """World boxes (N, 7) of all actors at time t, in the order of `actors`."""
        out = np.empty((len(self.actors), 7))
        out[:, 0], out[:, 1], out[:, 6] = self._stacked.state(float(t))
        out[:, 2] = self.ground_z + self.actor_sizes[:, 2] / 2.0
        out[:, 3:6] = self.actor_sizes
        return out

    def actor_box_track(self, index: int, times) -> np.ndarray:
        """World boxes (T, 7) of one actor at each of `times` (e.g. per LiDAR point time)."""
        x, y, yaw = self.actors[index].trajectory.state(np.asarray(times, dtype=float))
        size = self.actor_sizes[index]
        return np.stack(
            [
                x,
                y,
                np.full_like(x, self.ground_z + size[2] / 2),
                np.full_like(x, size[0]),
                np.full_like(x, size[1]),
                np.full_like(x, size[2]),
                yaw,
            ],
            axis=-1,
        )

    def ego_pose(self, t) -> np.ndarray:
        """4x4 world <- ego at time t (or (T, 4, 4) for an array of times)."""
        x, y, yaw = self.ego.state(t)
        x, y, yaw = np.atleast_1d(x), np.atleast_1d(y), np.atleast_1d(yaw)
        poses = np.tile(np.eye(4), (len(x), 1, 1))
        c, s = np.cos(yaw), np.sin(yaw)
        poses[:, 0, 0], poses[:, 0, 1], poses[:, 1, 0], poses[:, 1, 1] = c, -s, s, c
        poses[:, 0, 3], poses[:, 1, 3], poses[:, 2, 3] = x, y, self.ground_z + self.config.lidar_height
        return poses[0] if np.ndim(t) == 0 else poses

    def ego_box(self, t: float) -> np.ndarray:
        x, y, yaw = self.ego.state(t)
        l, w, h = self.config.ego_size
        return np.array([x, y, self.ground_z + h / 2.0, l, w, h, yaw])


# ----------------------------------------------------------------------------------------------
# planning


class _Planner:
    """Builds the actor list: candidates are accepted in order if they never collide."""

    def __init__(self, config: SceneConfig, rng: np.random.Generator):
        self.config = config
        self.rng = rng
        self.road = Road(config.road)
        self.times = GRID_START + TIME_STEP * np.arange(round((config.duration + 1.0 - GRID_START) / TIME_STEP) + 1)
        # collision checks every 0.1 s, in blocks of _BLOCK samples (the last time repeated to fill)
        times = np.arange(0.0, config.duration + 1e-9, 0.1)
        self.check_times = np.concatenate([times, np.full(-len(times) % _BLOCK, times[-1])])
        self.ego_stop = Stop(progress=config.crosswalk_s - config.ego_stop_before_crosswalk, dwell=config.ego_wait)
        style = DrivingStyle(config.ego_cruise_speed, config.ego_lateral_accel, accel=config.ego_accel)
        self.ego_arc, ego_d = plan_arc(
            self.road, self.times, 0.0, +1, constant_offset(-1.5 * config.lane_width), style, stops=(self.ego_stop,)
        )
        self.ego = road_trajectory(self.road, self.ego_arc, ego_d, self.road.heading(0.0))
        self.ego_arrival = float(self.times[np.argmax(self.ego_arc >= self.ego_stop.progress - 1e-6)])
        x, y, yaw = self.ego.state(self.check_times)
        l, w, _ = config.ego_size
        # footprint tracks (actor, block, time, x y l w yaw) of everything accepted so far, the ego
        # first, and the bounds (min/max xy) of each block: a cheap prefilter of the overlap test
        ego = _blocks(np.stack([x, y, np.full_like(x, l), np.full_like(x, w), yaw], axis=1))
        self._tracks = np.empty((64,) + ego.shape)  # grows by doubling; the first _count rows are used
        self._track_box_bounds = np.empty((64,) + (ego.shape[0], 2, 2))
        self._count = 0
        self._remember(ego, self._block_bounds(ego, config.collision_margin))
        self.actors: list[Actor] = []

    def ego_s(self, t: float) -> float:
        """The ego's arc length at time t."""
        return float(np.interp(t, self.times, self.ego_arc))

    def size(self, obj_type: str) -> tuple[float, float, float]:
        mean, spread = TYPE_SIZES[obj_type]
        return tuple(float(m + s * np.clip(self.rng.standard_normal(), -2.0, 2.0)) for m, s in zip(mean, spread))

    def vehicle_type(self) -> str:
        return "Van" if self.rng.random() < self.config.van_fraction else "Car"

    def propose(
        self, obj_type: str, trajectory: Trajectory, parked: bool = False, role: str = "ambient", size=None
    ) -> bool:
        """Accept the actor unless it would collide with the ego or an accepted actor."""
        size = size or self.size(obj_type)
        x, y, yaw = trajectory.state(self.check_times)
        footprint = _blocks(np.stack([x, y, np.full_like(x, size[0]), np.full_like(x, size[1]), yaw], axis=1))
        bounds = self._block_bounds(footprint, self.config.collision_margin)
        if self._collides(footprint, bounds, self.config.collision_margin):
            return False
        self._remember(footprint, bounds)
        self.actors.append(Actor(len(self.actors), obj_type, size, trajectory, parked, role))
        return True

    def _remember(self, footprint: np.ndarray, bounds: np.ndarray) -> None:
        if self._count == len(self._tracks):
            self._tracks = np.concatenate([self._tracks, np.empty_like(self._tracks)])
            self._track_box_bounds = np.concatenate([self._track_box_bounds, np.empty_like(self._track_box_bounds)])
        self._tracks[self._count] = footprint
        self._track_box_bounds[self._count] = bounds
        self._count += 1

    def clear_of_actors(self, box) -> bool:
        """Does a static box stay clear of the ego and of every accepted actor at all times?"""
        blocks = self._tracks.shape[1]
        footprint = np.tile([box[0], box[1], box[3], box[4], box[6]], (blocks, _BLOCK, 1))
        margin = self.config.static_margin
        return not self._collides(footprint, self._block_bounds(footprint, margin), margin)

    @staticmethod
    def _block_bounds(footprint: np.ndarray, margin: float) -> np.ndarray:
        """(block, min/max, xy) of a blocked footprint track, grown by its half diagonal and the margin."""
        reach = 0.5 * np.hypot(footprint[0, 0, 2], footprint[0, 0, 3]) + margin
        return np.stack([footprint[..., :2].min(axis=1) - reach, footprint[..., :2].max(axis=1) + reach], axis=1)

    def _collides(self, footprint: np.ndarray, bounds: np.ndarray, margin: float) -> bool:
        known = self._track_box_bounds[: self._count]
        near = np.all((known[:, :, 0] <= bounds[None, :, 1]) & (known[:, :, 1] >= bounds[None, :, 0]), axis=-1)
        actor, block = np.nonzero(near)
        return bool(len(actor)) and _footprints_overlap(footprint[block], self._tracks[actor, block], margin)

    def road_user(self, s_start, direction, lateral, style, **kw) -> Trajectory:
        return follow_road(self.road, self.times, s_start, direction, lateral, style, **kw)

    def start_to_meet(self, direction, lateral, style, target_s, target_t, **kw) -> float:
        """Start position such that the road user is at arc length target_s at time target_t."""
        s0 = target_s - direction * style.cruise_speed * target_t
        for _ in range(4):
            x, y, _ = self.road_user(s0, direction, lateral, style, **kw).state(target_t)
            s0 += target_s - self._arc_of(x, y, target_s)
        return s0

    def _arc_of(self, x, y, near_s):
        s = np.arange(near_s - 80.0, near_s + 80.0, 0.1)
        cx, cy, _ = self.road.pose(s)
        return float(s[np.argmin(np.hypot(cx - x, cy - y))])


_BLOCK = 20  # collision-check samples per block (2 s)


def _blocks(track: np.ndarray) -> np.ndarray:
    """(T, 5) footprint track -> (T / _BLOCK, _BLOCK, 5)."""
    return track.reshape(-1, _BLOCK, track.shape[-1])


def _footprints_overlap(a: np.ndarray, b: np.ndarray, margin: float) -> bool:
    """Does any footprint of `a` overlap the one of `b` at the same index (separating axes)?

    Footprints are `x y l w yaw` rows in arrays that broadcast against each other, e.g. one
    candidate's track (1, T, 5) against all accepted tracks (A, T, 5).
    """
    shape = np.broadcast_shapes(a.shape, b.shape)
    offset = b[..., :2] - a[..., :2]
    reach = 0.5 * (np.hypot(a[..., 2], a[..., 3]) + np.hypot(b[..., 2], b[..., 3])) + margin
    near = np.nonzero(offset[..., 0] ** 2 + offset[..., 1] ** 2 < reach**2)  # cheap test first
    if len(near[0]) == 0:
        return False
    a, b, centre = np.broadcast_to(a, shape)[near], np.broadcast_to(b, shape)[near], offset[near]
    separated = np.zeros(len(a), dtype=bool)
    for box in (a, b):
        for axis_angle in (box[:, 4], box[:, 4] + math.pi / 2):
            ux, uy = np.cos(axis_angle), np.sin(axis_angle)
            dist = np.abs(centre[:, 0] * ux + centre[:, 1] * uy)
            separated |= dist > _half_extent(a, ux, uy) + _half_extent(b, ux, uy) + margin
    return bool((~separated).any())


def _half_extent(box: np.ndarray, ux, uy) -> np.ndarray:
    c, s = np.cos(box[:, 4]), np.sin(box[:, 4])
    return 0.5 * box[:, 2] * np.abs(c * ux + s * uy) + 0.5 * box[:, 3] * np.abs(-s * ux + c * uy)


def build_scene(config: SceneConfig = SceneConfig(), seed: int = 0) -> Scene:
    """Plan the world for `seed` (same seed and config -> the same scene, bit for bit)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 1]))
    planner = _Planner(config, rng)
    span = (-30.0, planner.ego_s(config.duration) + 90.0)
    _add_crossing(planner)
    _add_overtakes(planner)
    if config.ambient_traffic:
        _add_parked(planner, span)
        _add_traffic(planner, span)
        _add_pedestrians(planner, span)
        _add_cyclists(planner, span)
    static = _static_world(planner, span)
    return Scene(config, planner.road, planner.ego, tuple(planner.actors), tuple(static))


def _add_crossing(p: _Planner) -> None:
    """Two pedestrians pass each other on the crosswalk while the ego waits in front of it."""
    c = p.config
    walk = DrivingStyle(cruise_speed=0.0)
    curb = c.sidewalk[0]
    t0 = p.ego_arrival
    # from the central refuge to the right sidewalk, and from the right sidewalk to the refuge
    for s_shift, (start, end), t_start, speed in (
        (-0.5, (0.0, -curb), t0 - 5.0, 1.4),
        (0.5, (-curb, 0.0), t0 - 4.0, 1.3),
    ):
        s = c.crosswalk_s + s_shift
        lateral = LateralProfile((t_start, t_start + abs(end - start) / speed), (start, end), smooth=False)
        p.propose("Pedestrian", p.road_user(s, +1, lateral, walk), role="crossing")
    # a third waits on the far sidewalk for the whole scene
    rest_yaw = p.road.heading(c.crosswalk_s) - math.pi / 2
    x, y = p.road.frenet_to_world(c.crosswalk_s + 1.0, curb + 0.4)
    p.propose("Pedestrian", Trajectory.stationary(float(x), float(y), rest_yaw), role="waiting")


def _add_overtakes(p: _Planner) -> None:
    """A lead car, an oncoming car overtaking a slower one, a car overtaking the ego and cutting in,
    and a parked car pulling out."""
    c, lw = p.config, p.config.lane_width
    ego_lane, fast_lane = -1.5 * lw, -0.5 * lw
    p.propose("Car", p.road_user(22.0, +1, constant_offset(ego_lane), DrivingStyle(13.0, 2.5)), role="lead")
    # oncoming: D (fast lane) draws level with E (slow lane) ahead of the waiting ego, then cuts into E's lane
    t_pass = p.ego_arrival
    meet_s = c.crosswalk_s + 22.0
    slow, fast = DrivingStyle(6.0, 2.5), DrivingStyle(12.0, 3.0)
    s_e = p.start_to_meet(-1, constant_offset(1.5 * lw), slow, meet_s, t_pass)
    p.propose(p.vehicle_type(), p.road_user(s_e, -1, constant_offset(1.5 * lw), slow), role="overtaken")
    merge = LateralProfile((t_pass + 3.0, t_pass + 6.0), (0.5 * lw, 1.5 * lw))
    s_d = p.start_to_meet(-1, merge, fast, meet_s, t_pass)
    p.propose("Car", p.road_user(s_d, -1, merge, fast), role="overtaking")
    # same direction: F draws level with the ego after the bend and cuts in ahead of it
    bend_end = sum(seg.length for seg in c.road[:-1])
    t_cut = float(np.interp(bend_end + 10.0, p.ego_arc, p.times))
    cut_in = LateralProfile((t_cut + 2.0, t_cut + 5.0), (fast_lane, ego_lane))
    quick = DrivingStyle(15.0, 3.0)
    s_f = p.start_to_meet(+1, cut_in, quick, p.ego_s(t_cut), t_cut)
    p.propose("Car", p.road_user(s_f, +1, cut_in, quick), role="cut_in")
    # oncoming side: a parked car pulls out into the slow lane once the ego moves on from the crossing
    t_go = p.ego_arrival + c.ego_wait + 3.0
    pull_out = LateralProfile((t_go + 0.5, t_go + 4.5), (c.parking_d, 1.5 * lw))
    leaving = DrivingStyle(9.0, 2.5, from_rest=True)
    p.propose(
        p.vehicle_type(), p.road_user(c.crosswalk_s + 25.0, -1, pull_out, leaving, start_time=t_go), role="pull_out"
    )


def _add_parked(p: _Planner, span) -> None:
    c = p.config
    slot = 6.5
    for side in (-1, +1):
        for s in np.arange(span[0], span[1], slot):
            if abs(p.road.curvature(s)) > 0 or abs(p.road.curvature(s + slot)) > 0 or p.rng.random() > c.parking_fill:
                continue
            obj_type = p.vehicle_type()
            size = p.size(obj_type)
            centre = s + 0.5 * slot + p.rng.uniform(-0.4, 0.4)
            d = side * (c.parking_d + p.rng.uniform(-0.15, 0.15))
            x, y = p.road.frenet_to_world(centre, d)
            yaw = p.road.heading(centre) + (0.0 if side < 0 else math.pi) + p.rng.normal(0.0, 0.03)
            p.propose(obj_type, Trajectory.stationary(float(x), float(y), float(yaw)), parked=True, size=size)


def _add_traffic(p: _Planner, span) -> None:
    """Oncoming cars in both lanes and same-direction cars overtaking the ego in the fast lane."""
    c, lw = p.config, p.config.lane_width
    reach = c.duration * 12.0
    # (lateral offset, speed, direction, spacing factor)
    for offset, speed, direction, sparse in (
        (0.5 * lw, 11.0, -1, 1.0),
        (1.5 * lw, 8.0, -1, 1.6),
        (-0.5 * lw, 12.0, +1, 1.0),
    ):
        style = DrivingStyle(speed, 2.5)
        s = span[0] + p.rng.uniform(*c.oncoming_gap) if direction < 0 else -reach / 2
        end = span[1] + reach if direction < 0 else span[0]
        while s < end:
            p.propose(p.vehicle_type(), p.road_user(s, direction, constant_offset(offset), style))
            s += p.rng.uniform(*c.oncoming_gap) * sparse


def _add_pedestrians(p: _Planner, span) -> None:
    c = p.config
    for side, gap in zip((-1, +1), c.pedestrian_gap):
        s = span[0]
        while s < span[1]:
            s += p.rng.uniform(*gap)
            d = side * p.rng.uniform(c.sidewalk[0], c.sidewalk[1] - 0.8)
            if p.rng.random() < c.standing_pedestrian_fraction:
                x, y = p.road.frenet_to_world(s, d)
                yaw = p.road.heading(s) + p.rng.uniform(-math.pi, math.pi)
                p.propose("Pedestrian", Trajectory.stationary(float(x), float(y), float(yaw)))
                continue
            direction = 1 if p.rng.random() < 0.5 else -1
            style = DrivingStyle(p.rng.uniform(1.0, 1.6), lateral_accel=50.0)
            p.propose("Pedestrian", p.road_user(s, direction, constant_offset(d), style))
            if p.rng.random() < c.group_fraction:  # a companion walking alongside, further from the kerb
                p.propose(
                    "Pedestrian", p.road_user(s + 0.3, direction, constant_offset(d + side * 0.8), style), role="group"
                )


def _add_cyclists(p: _Planner, span) -> None:
    c = p.config
    for side, direction in ((-1, +1), (+1, -1)):
        s = span[0] + p.rng.uniform(0.0, c.cyclist_gap[0])
        while s < span[1] + 100.0:
            style = DrivingStyle(p.rng.uniform(3.5, 6.0), lateral_accel=1.5)
            d = side * c.bike_lane_d
            p.propose("Cyclist", p.road_user(s, direction, constant_offset(d), style))
            s += p.rng.uniform(*c.cyclist_gap)


# ----------------------------------------------------------------------------------------------
# static world


def _static_world(p: _Planner, span) -> list[StaticPrimitive]:
    """Buildings (or a wall), poles, trees, the island and the parked vehicles, clear of every actor."""
    c = p.config
    centreline = cKDTree(p.road.sample(span[0] - 200.0, span[1] + 200.0, 0.5))
    placed: list[StaticPrimitive] = []

    def place(kind: str, box, clearance: float, overlap_margin: float | None = 0.5, overhead: bool = False) -> bool:
        """Add `box` if it keeps `clearance` from the centreline and, unless it is `overhead` (above
        the actors' heads), overlaps no actor (nor, with a margin given, any other placed primitive)."""
        if not np.all(centreline.query(_footprint_points(box))[0] >= clearance):
            return False
        if not overhead and not p.clear_of_actors(box):
            return False
        if overlap_margin is not None and placed:
            others = np.array([[q.box[0], q.box[1], q.box[3], q.box[4], q.box[6]] for q in placed])
            if _footprints_overlap(np.array([[box[0], box[1], box[3], box[4], box[6]]]), others, overlap_margin):
                return False
        placed.append(StaticPrimitive(kind, tuple(float(v) for v in box)))
        return True

    for side in c.building_sides:
        _add_buildings(p, span, side, place)
    if c.wall_side:
        _add_wall(p, span, c.wall_side, place)
    if c.street_furniture:
        _add_street_furniture(p, span, place)
    placed += _roundabout_island(p)
    for actor in p.actors:
        if actor.parked:
            x, y, yaw = actor.trajectory.state(0.0)
            l, w, h = actor.size
            placed.append(
                StaticPrimitive("parked_vehicle", (float(x), float(y), h / 2, l, w, h, float(yaw)), actor.actor_id)
            )
    return placed


def _add_buildings(p: _Planner, span, side: int, place) -> None:
    c, rng, road = p.config, p.rng, p.road
    s = span[0]
    while s < span[1]:
        frontage = rng.uniform(*c.building_frontage)
        depth, height = rng.uniform(8.0, 16.0), rng.uniform(5.0, 18.0)
        centre = s + frontage / 2
        x, y = road.frenet_to_world(centre, side * (c.building_setback + depth / 2 + rng.uniform(0.0, 2.0)))
        place("building", (x, y, height / 2, frontage, depth, height, road.heading(centre)), c.building_setback - 0.3)
        s += frontage + rng.uniform(*c.building_gap)


def _add_wall(p: _Planner, span, side: int, place) -> None:
    """An unbroken 4 m wall at the building line, in 10 m panels (they follow curves)."""
    c, road = p.config, p.road
    for s in np.arange(span[0] - 100.0, span[1] + 200.0, 10.0):
        x, y = road.frenet_to_world(s + 5.0, side * (c.building_setback + 0.25))
        place("wall", (x, y, 2.0, 10.0, 0.5, 4.0, road.heading(s + 5.0)), c.building_setback - 0.3, overlap_margin=None)


def _add_street_furniture(p: _Planner, span, place) -> None:
    """Street lights at the kerb and trees at the back of the sidewalks (none on the crosswalk)."""
    c, rng, road = p.config, p.rng, p.road
    for s in np.arange(span[0], span[1], c.pole_spacing):
        for side in (-1, +1):
            if abs(s + side * 3.0 - c.crosswalk_s) >= 4.0:
                x, y = road.frenet_to_world(s + side * 3.0, side * c.pole_d)
                place("pole", (x, y, 3.5, 0.25, 0.25, 7.0, road.heading(s)), c.pole_d - 0.2)
    tree_d = c.tree_d
    for s in np.arange(span[0] + c.tree_spacing / 2, span[1], c.tree_spacing):
        for side in (-1, +1):
            s_tree = s + rng.uniform(-2.0, 2.0)
            crown = rng.uniform(2.0, 3.5)
            x, y = road.frenet_to_world(s_tree, side * tree_d)
            if abs(s_tree - c.crosswalk_s) >= 4.0 and place(
                "tree_trunk", (x, y, 1.25, 0.35, 0.35, 2.5, 0.0), tree_d - 0.3
            ):
                place(
                    "tree_crown",
                    (x, y, 2.5 + crown / 2, crown, crown, crown, 0.0),
                    0.0,
                    overlap_margin=None,
                    overhead=True,
                )


def _roundabout_island(p: _Planner) -> list[StaticPrimitive]:
    """A monument and trees at the centre of the longest left arc of the road."""
    segments = p.road.segments
    best = max(range(len(segments)), key=lambda i: segments[i].length if segments[i].curvature > 0 else -1.0)
    if segments[best].curvature <= 0:
        return []
    radius = 1.0 / segments[best].curvature
    s_mid = sum(seg.length for seg in segments[:best]) + segments[best].length / 2
    cx, cy = p.road.frenet_to_world(s_mid, radius)
    out = [StaticPrimitive("island", (float(cx), float(cy), 2.0, 3.0, 3.0, 4.0, 0.0))]
    for angle in (0.0, 2.1, 4.2):
        x, y = float(cx) + 3.2 * math.cos(angle), float(cy) + 3.2 * math.sin(angle)
        out.append(StaticPrimitive("tree_trunk", (x, y, 1.25, 0.35, 0.35, 2.5, 0.0)))
        out.append(StaticPrimitive("tree_crown", (x, y, 3.75, 2.5, 2.5, 2.5, 0.0)))
    return out


def _footprint_points(box) -> np.ndarray:
    """Corners and edge midpoints of a box footprint (8, 2)."""
    x, y, _, l, w, _, yaw = box
    c, s = math.cos(yaw), math.sin(yaw)
    local = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1], [1, 0], [-1, 0], [0, 1], [0, -1]]) * [l / 2, w / 2]
    return np.stack([x + c * local[:, 0] - s * local[:, 1], y + s * local[:, 0] + c * local[:, 1]], axis=1)
