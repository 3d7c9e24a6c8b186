"""The road of the synthetic scene: a centreline made of straight and circular segments.

Positions along the road use Frenet coordinates (s, d): s the arc length along the centreline,
d the signed lateral offset (positive to the left of the driving direction of increasing s).
Before its start and after its end the road continues straight, so any s is valid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RoadSegment:
    """One piece of centreline: `length` metres with constant `curvature` (1/m, positive turns left)."""

    length: float
    curvature: float = 0.0


def arc(radius: float, degrees: float) -> RoadSegment:
    """A circular segment turning `degrees` (positive left) on a circle of `radius` metres."""
    return RoadSegment(length=abs(math.radians(degrees)) * radius, curvature=math.copysign(1.0 / radius, degrees))


class Road:
    """Centreline built from segments, starting at `start_xy` heading `start_heading` (radians, world z-up)."""

    def __init__(self, segments: tuple[RoadSegment, ...], start_xy=(0.0, 0.0), start_heading: float = 0.0):
        if not segments:
            raise ValueError("a road needs at least one segment")
        self.segments = tuple(segments)
        n = len(segments)
        self._s0 = np.zeros(n)
        self._x0 = np.zeros(n)
        self._y0 = np.zeros(n)
        self._h0 = np.zeros(n)
        self._k = np.array([seg.curvature for seg in segments], dtype=float)
        x, y, h, s = float(start_xy[0]), float(start_xy[1]), float(start_heading), 0.0
        for i, seg in enumerate(segments):
            self._s0[i], self._x0[i], self._y0[i], self._h0[i] = s, x, y, h
            x, y, h = _advance(x, y, h, seg.curvature, seg.length)
            s += seg.length
        self.length = s
        self._end = (x, y, h)

    def _locate(self, s):
        s = np.asarray(s, dtype=float)
        idx = np.clip(np.searchsorted(self._s0, s, side="right") - 1, 0, len(self.segments) - 1)
        u = s - self._s0[idx]
        x0, y0, h0, k = self._x0[idx], self._y0[idx], self._h0[idx], self._k[idx]
        before = u < 0.0
        after = s > self.length
        k = np.where(before | after, 0.0, k)
        ex, ey, eh = self._end
        x0, y0, h0 = np.where(after, ex, x0), np.where(after, ey, y0), np.where(after, eh, h0)
        u = np.where(after, s - self.length, u)
        return x0, y0, h0, k, u

    def pose(self, s):
        """Centreline point and heading at arc length s (arrays broadcast): (x, y, heading)."""
        x0, y0, h0, k, u = self._locate(s)
        return _advance(x0, y0, h0, k, u)

    def curvature(self, s):
        return self._locate(s)[3]

    def frenet_to_world(self, s, d):
        """World (x, y) of the point at arc length s, lateral offset d (left positive)."""
        x, y, h = self.pose(s)
        d = np.asarray(d, dtype=float)
        return x - d * np.sin(h), y + d * np.cos(h)

    def heading(self, s):
        return self.pose(s)[2]

    def sample(self, s_from: float, s_to: float, step: float = 1.0) -> np.ndarray:
        """Centreline points (N, 2) every `step` metres — for clearance checks."""
        s = np.arange(s_from, s_to + step, step)
        x, y, _ = self.pose(s)
        return np.stack([x, y], axis=1)


def _advance(x0, y0, h0, k, u):
    """Move u metres along a circle of curvature k (straight when k == 0) from (x0, y0, h0)."""
    k = np.asarray(k, dtype=float)
    straight = np.abs(k) < 1e-12
    safe_k = np.where(straight, 1.0, k)
    h = h0 + k * u
    x = np.where(straight, x0 + u * np.cos(h0), x0 + (np.sin(h) - np.sin(h0)) / safe_k)
    y = np.where(straight, y0 + u * np.sin(h0), y0 - (np.cos(h) - np.cos(h0)) / safe_k)
    if np.ndim(x) == 0:
        return float(x), float(y), float(h)
    return x, y, h
