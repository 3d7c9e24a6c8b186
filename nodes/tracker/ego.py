"""Ego poses the tracker can safely compensate with, from a pose source that may be unreliable.

A LiDAR odometry (KISS-ICP) that loses its constraints drifts silently; its poses after such a
stretch are in a drifted world. `EgoPoseChain` turns the stream of (pose, reliable) into a chain of
poses built only from trusted frame-to-frame motion: between two consecutive reliable poses the
measured motion; for an unreliable frame, and for the first reliable frame after one, the last
trusted per-frame motion again (a constant-velocity ego prediction). Pure: no zenoh.
"""

from __future__ import annotations

import numpy as np


class EgoPoseChain:
    def __init__(self) -> None:
        self.chained: np.ndarray | None = None  # last pose handed out, world' <- ego
        self.measured: np.ndarray | None = None  # last reliable measured pose, world <- ego
        self.velocity = np.eye(4)  # last trusted motion ego_{k-1} <- ego_k
        self.previous_reliable = False
        self.unreliable_frames = 0

    def __call__(self, pose: np.ndarray, reliable: bool) -> np.ndarray | None:
        """The pose to give the tracker for this frame (None before the first reliable pose)."""
        pose = np.asarray(pose, float)
        if not reliable:
            self.unreliable_frames += 1
        if self.chained is None:
            if reliable:
                self.chained, self.measured, self.previous_reliable = pose, pose, True
            return self.chained
        if reliable and self.previous_reliable:
            self.velocity = np.linalg.solve(self.measured, pose)
        self.chained = self.chained @ self.velocity
        if reliable:
            self.measured = pose
        self.previous_reliable = reliable
        return self.chained
