"""Motion of the ego vehicle and the actors: speed profiles along the road and sampled trajectories.

A trajectory is planned once on a fine time grid (`TIME_STEP`) and evaluated at any continuous
time by linear interpolation, so every sensor model (camera labels now, a sweeping LiDAR later)
sees one consistent world.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nodes.detector_replay.synth.road import Road

TIME_STEP = 0.01  # s, planning grid; interpolation error is far below a millimetre
GRID_START = -1.0  # s, the grid starts before the first frame (t = 0) so a sensor sweeping around it sees motion
_REST_SPEED = 0.05  # m/s: below this the heading is held (a standing actor keeps facing its way)


@dataclass(frozen=True)
class Stop:
    """Stand still at `progress` metres along the path for `dwell` seconds."""

    progress: float
    dwell: float


@dataclass(frozen=True)
class DrivingStyle:
    """How a road user takes the road: cruise speed, comfort limits (SI units)."""

    cruise_speed: float
    lateral_accel: float = 2.0  # m/s^2, sets the speed in curves: v = sqrt(a / curvature)
    accel: float = 1.5  # m/s^2
    decel: float = 2.0  # m/s^2
    from_rest: bool = False  # starts standing (pulls out of a parking slot, waits at a kerb)


def plan_progress(
    road: Road,
    s_start: float,
    direction: int,
    offset: float,
    style: DrivingStyle,
    stops: tuple[Stop, ...],
    start_time: float,
    duration: float,
    times: np.ndarray,
) -> np.ndarray:
    """Centreline distance travelled at each of `times` by a road user in the lane at `offset`.

    Speeds (along the lane, which is longer than the centreline on the outside of a curve) are
    planned over distance — cumulative minima give the acceleration and braking limits in
    closed form — then integrated into time and inverted to progress(t).
    """
    if style.cruise_speed <= 0.0:
        return np.zeros_like(times)
    horizon = style.cruise_speed * (duration + sum(stop.dwell for stop in stops)) + 50.0
    step = 0.25
    p = np.arange(0.0, horizon + step, step)  # progress of the centreline point (s units)
    k_centre = road.curvature(s_start + direction * p)
    stretch = np.maximum(0.05, 1.0 - k_centre * offset)  # lane length per centreline length
    lane = np.concatenate([[0.0], np.cumsum(0.5 * (stretch[:-1] + stretch[1:]) * step)])
    k_lane = np.abs(k_centre) / stretch
    v_sq = np.minimum(style.cruise_speed**2, style.lateral_accel / np.maximum(k_lane, 1e-9))
    pinned = [0] if style.from_rest else []
    pinned += [int(round(stop.progress / step)) for stop in stops if 0.0 < stop.progress < horizon]
    v_sq[pinned] = 0.0
    # braking: v(l)^2 <= v(m)^2 + 2 b (m - l) for every m ahead (l = distance along the lane)
    v_sq = np.minimum.accumulate((v_sq + 2.0 * style.decel * lane)[::-1])[::-1] - 2.0 * style.decel * lane
    # accelerating: v(l)^2 <= v(m)^2 + 2 a (l - m) for every m behind
    v_sq = np.minimum.accumulate(v_sq - 2.0 * style.accel * lane) + 2.0 * style.accel * lane
    v = np.sqrt(np.maximum(v_sq, 0.0))
    dt = 2.0 * np.diff(lane) / np.maximum(v[:-1] + v[1:], 1e-9)  # exact for constant acceleration per step
    t_of_p = start_time + np.concatenate([[0.0], np.cumsum(dt)])
    for stop in sorted(stops, key=lambda stop: -stop.progress):
        i = int(round(stop.progress / step))
        if 0 < i < len(p) - 1:  # stand at p[i] from its arrival time for the dwell: a node of no motion
            t_of_p = np.concatenate([t_of_p[: i + 1], [t_of_p[i] + stop.dwell], t_of_p[i + 1 :] + stop.dwell])
            p, lane, v = (np.concatenate([a[: i + 1], [a[i]], a[i + 1 :]]) for a in (p, lane, v))
    return _constant_acceleration_progress(times, t_of_p, p, lane, v)


def _constant_acceleration_progress(times, t_nodes, p, lane, v) -> np.ndarray:
    """Progress at `times` moving with constant acceleration between consecutive nodes."""
    i = np.clip(np.searchsorted(t_nodes, times, side="right") - 1, 0, len(t_nodes) - 2)
    tau = np.clip(times - t_nodes[i], 0.0, t_nodes[i + 1] - t_nodes[i])
    seg = lane[i + 1] - lane[i]
    moving = seg > 0.0
    accel = np.where(moving, (v[i + 1] ** 2 - v[i] ** 2) / (2.0 * np.where(moving, seg, 1.0)), 0.0)
    along = np.clip(v[i] * tau + 0.5 * accel * tau * tau, 0.0, seg)
    progress = p[i] + np.where(moving, (p[i + 1] - p[i]) * along / np.where(moving, seg, 1.0), 0.0)
    stretch = (lane[1] - lane[0]) / (p[1] - p[0])
    before = v[0] * np.minimum(times - t_nodes[0], 0.0) / stretch  # arriving at the initial speed
    return progress + before


@dataclass(frozen=True)
class LateralProfile:
    """Lateral offset d(t): holds `offsets[i]` at `times[i]`, blends between keyframes.

    `smooth` blends with a smoothstep (vehicles changing lanes); otherwise linearly (pedestrians
    walking across at constant speed).
    """

    times: tuple[float, ...]
    offsets: tuple[float, ...]
    smooth: bool = True

    def __call__(self, t: np.ndarray) -> np.ndarray:
        times = np.asarray(self.times, dtype=float)
        offsets = np.asarray(self.offsets, dtype=float)
        if len(times) == 1:
            return np.full_like(t, offsets[0])
        idx = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
        span = times[idx + 1] - times[idx]
        u = np.clip((t - times[idx]) / np.where(span > 0, span, 1.0), 0.0, 1.0)
        if self.smooth:
            u = u * u * (3.0 - 2.0 * u)
        return offsets[idx] + u * (offsets[idx + 1] - offsets[idx])


def constant_offset(d: float) -> LateralProfile:
    return LateralProfile(times=(0.0,), offsets=(d,))


class Trajectory:
    """Planar motion (x, y, yaw) on the ground, sampled every TIME_STEP from t = `start` (axis 0;
    more columns hold more actors).

    Evaluated anywhere by linear interpolation (yaw unwrapped first); clamped beyond the grid.
    """

    def __init__(self, x: np.ndarray, y: np.ndarray, yaw: np.ndarray, start: float = GRID_START):
        self.start = start
        self.x = np.asarray(x, dtype=float)
        self.y = np.asarray(y, dtype=float)
        self.yaw = np.unwrap(np.asarray(yaw, dtype=float), axis=0)

    @classmethod
    def stationary(cls, x: float, y: float, yaw: float, samples: int = 2) -> Trajectory:
        return cls(np.full(samples, x), np.full(samples, y), np.full(samples, yaw))

    def _weights(self, t):
        pos = np.clip((np.asarray(t, dtype=float) - self.start) / TIME_STEP, 0.0, len(self.x) - 1.0)
        i = np.minimum(np.floor(pos).astype(np.int64), len(self.x) - 2)
        return i, pos - i

    def state(self, t):
        """(x, y, yaw) at time(s) t."""
        i, w = self._weights(t)
        x = self.x[i] * (1 - w) + self.x[i + 1] * w
        y = self.y[i] * (1 - w) + self.y[i + 1] * w
        yaw = self.yaw[i] * (1 - w) + self.yaw[i + 1] * w
        return x, y, yaw

    def speed(self, t):
        """Ground speed (m/s) at time(s) t, from the grid's finite differences."""
        i, _ = self._weights(t)
        return np.hypot(self.x[i + 1] - self.x[i], self.y[i + 1] - self.y[i]) / TIME_STEP


def plan_arc(
    road: Road,
    times: np.ndarray,
    s_start: float,
    direction: int,
    lateral: LateralProfile,
    style: DrivingStyle,
    stops: tuple[Stop, ...] = (),
    start_time: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Arc length s(t) and lateral offset d(t) of a road user at `times` (direction +1: increasing s)."""
    d = lateral(times)
    progress = plan_progress(
        road, s_start, direction, float(np.mean(d)), style, stops, start_time, float(times[-1]), times
    )
    return s_start + direction * progress, d


def road_trajectory(road: Road, s: np.ndarray, d: np.ndarray, rest_yaw: float) -> Trajectory:
    x, y = road.frenet_to_world(s, d)
    return Trajectory(x, y, heading_from_motion(x, y, rest_yaw))


def follow_road(
    road: Road,
    times: np.ndarray,
    s_start: float,
    direction: int,
    lateral: LateralProfile,
    style: DrivingStyle,
    stops: tuple[Stop, ...] = (),
    start_time: float = 0.0,
) -> Trajectory:
    """A road user moving along the road; standing still, it faces along its lane."""
    s, d = plan_arc(road, times, s_start, direction, lateral, style, stops, start_time)
    return road_trajectory(road, s, d, road.heading(s_start) + (0.0 if direction > 0 else math.pi))


def heading_from_motion(x: np.ndarray, y: np.ndarray, rest_yaw: float) -> np.ndarray:
    """Yaw along the direction of motion; while standing, the heading of the nearest motion."""
    vx, vy = np.gradient(x, TIME_STEP), np.gradient(y, TIME_STEP)
    moving = np.hypot(vx, vy) > _REST_SPEED
    yaw = np.where(moving, np.arctan2(vy, vx), np.nan)
    if not moving.any():
        return np.full_like(x, rest_yaw)
    idx = np.arange(len(yaw))
    last_moving = np.maximum.accumulate(np.where(moving, idx, -1))
    next_moving = np.minimum.accumulate(np.where(moving, idx, len(idx))[::-1])[::-1]
    source = np.where(last_moving >= 0, last_moving, next_moving)
    return yaw[source]
