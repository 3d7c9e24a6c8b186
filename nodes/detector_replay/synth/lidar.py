"""A simulated 64-beam spinning LiDAR sampling the synthetic `Scene`.

Geometry: the ground (a square of the sensor's range around the ego), every static primitive
(buildings, poles, tree trunks and crowns, the island) and every actor, all as box meshes, cast
with `open3d.t.geometry.RaycastingScene`.

Timing: the sensor turns clockwise (seen from above) once per `period`, starting and ending
behind the car and facing forward (+x) at the frame's timestamp, as KITTI's HDL-64E does. Every
azimuth column is cast from the ego pose at its own capture time, and the sweep is split into
`sectors`, each with the actors placed at the sector's middle time, so a scan shows the rolling
shutter of the ego's and the actors' motion.

Output points are in the sensor (= ego) frame at each point's capture time, unlike a deskewed
scan: `x y z intensity` with per-point times relative to the frame timestamp (see
pipeline/formats/velodyne.py for the files).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import open3d as o3d

from nodes.detector_replay.synth.scene import Scene, build_scene
from pipeline.formats.velodyne import write_scan
from pipeline.geometry import box_corners

# the 12 triangles of a box from its 8 corners (bottom 0-3 then top 4-7, counter-clockwise)
_BOX_TRIANGLES = np.array(
    [
        [0, 2, 1],
        [0, 3, 2],
        [4, 5, 6],
        [4, 6, 7],  # bottom, top
        [0, 1, 5],
        [0, 5, 4],
        [1, 2, 6],
        [1, 6, 5],
        [2, 3, 7],
        [2, 7, 6],
        [3, 0, 4],
        [3, 4, 7],
    ],
    dtype=np.uint32,
)
_TRIANGLES_PER_BOX = len(_BOX_TRIANGLES)

# reflectivity (KITTI intensity, 0..1) per surface kind
INTENSITY = {
    "ground": 0.25,
    "building": 0.35,
    "wall": 0.35,
    "pole": 0.6,
    "tree_trunk": 0.3,
    "tree_crown": 0.15,
    "island": 0.4,
    "parked_vehicle": 0.7,
    "actor": 0.7,
}


@dataclass(frozen=True)
class LidarConfig:
    """The sensor model (angles in degrees, distances in metres, times in seconds)."""

    beams: int = 64
    elevation_top: float = 2.0  # the HDL-64E's vertical field of view
    elevation_bottom: float = -24.9
    azimuth_steps: int = 2000  # columns per revolution
    max_range: float = 120.0
    min_range: float = 1.0
    range_noise: float = 0.02  # standard deviation of the Gaussian range error
    period: float = 0.1  # one revolution per frame at 10 Hz
    sectors: int = 16  # actors are re-placed for each of this many azimuth sectors
    intensity_noise: float = 0.03
    ground_cell: float = 1.0  # grid step of the ground mesh
    ground_roughness: float = 0.06  # RMS height of the ground mesh's vertices
    ground_wavelengths: tuple[float, float] = (1.0, 5.0)  # of the plane waves sampled at the vertices
    ground_waves: int = 12


@dataclass
class LidarScan:
    """One revolution: points in the sensor frame, their capture times, and per-actor ray counts."""

    points: np.ndarray  # (N, 4) float32 x y z intensity
    times: np.ndarray  # (N,) float32 s relative to the frame timestamp
    actor_hits: np.ndarray  # (A,) rays whose first hit is the actor, in the order of scene.actors
    actor_rays: np.ndarray  # (A,) rays that would hit the actor if nothing stood in between


@dataclass(frozen=True)
class OcclusionThresholds:
    """KITTI-style occlusion levels from the visible share of an actor's rays."""

    fully_visible: float = 0.8  # share of rays reaching the actor for level 0
    partly_occluded: float = 0.3  # ... for level 1; below it (but > 0 rays in view) level 2


def occlusion_levels(scan: LidarScan, thresholds: OcclusionThresholds = OcclusionThresholds()) -> np.ndarray:
    """Per actor: 0 fully visible, 1 partly occluded, 2 largely occluded, 3 unknown (no ray of the
    sensor points at it: out of range or field of view)."""
    share = scan.actor_hits / np.maximum(scan.actor_rays, 1)
    levels = np.where(share >= thresholds.fully_visible, 0, np.where(share >= thresholds.partly_occluded, 1, 2))
    return np.where(scan.actor_rays > 0, levels, 3).astype(np.int64)


def box_mesh(boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Boxes (N, 7) -> vertices (8N, 3) float32 and triangles (12N, 3) uint32; triangle
    `k` belongs to box `k // 12`."""
    corners = box_corners(boxes).reshape(-1, 3).astype(np.float32)
    offsets = (np.arange(len(boxes), dtype=np.uint32) * 8)[:, None, None]
    return corners, (_BOX_TRIANGLES[None] + offsets).reshape(-1, 3)


class LidarSimulator:
    """Casts scans of one scene; `scan(t)` is deterministic for a given (seed, t)."""

    def __init__(self, scene: Scene, config: LidarConfig = LidarConfig(), seed: int = 0):
        self.scene = scene
        self.config = config
        self.seed = seed
        c = config
        elevation = np.radians(np.linspace(c.elevation_top, c.elevation_bottom, c.beams))
        # column j is captured at phase (j + 0.5) / steps of the revolution, azimuth +pi -> -pi
        phase = (np.arange(c.azimuth_steps) + 0.5) / c.azimuth_steps
        self.column_offsets = (phase - 0.5) * c.period
        azimuth = math.pi - 2.0 * math.pi * phase
        ce, se = np.cos(elevation), np.sin(elevation)
        # directions (columns, beams, 3) in the sensor frame
        self.directions = np.stack(
            [
                np.cos(azimuth)[:, None] * ce[None, :],
                np.sin(azimuth)[:, None] * ce[None, :],
                np.broadcast_to(se[None, :], (c.azimuth_steps, c.beams)),
            ],
            axis=-1,
        )
        self.sector_of_column = np.minimum((phase * c.sectors).astype(np.int64), c.sectors - 1)
        self.sector_offsets = np.array(
            [self.column_offsets[self.sector_of_column == k].mean() for k in range(c.sectors)]
        )
        static = [p for p in scene.static if p.actor_id < 0]  # parked vehicles are meshed as actors
        self.static_boxes = np.array([p.box for p in static], dtype=float).reshape(-1, 7)
        self.static_intensity = np.array([INTENSITY.get(p.kind, 0.3) for p in static], dtype=np.float32)
        wave_rng = np.random.default_rng(np.random.SeedSequence([seed, 11]))
        wavelength = wave_rng.uniform(*c.ground_wavelengths, c.ground_waves)
        direction = wave_rng.uniform(0.0, 2.0 * math.pi, c.ground_waves)
        # rows (kx, ky, phase) of the ground's plane waves
        self._wave_vectors = np.stack(
            [
                2.0 * math.pi / wavelength * np.cos(direction),
                2.0 * math.pi / wavelength * np.sin(direction),
                wave_rng.uniform(0.0, 2.0 * math.pi, c.ground_waves),
            ],
            axis=1,
        )

    def scan(self, t: float) -> LidarScan:
        """The revolution facing forward at time t."""
        c = self.config
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, 7, int(round(t * 1000))]))
        poses = self.scene.ego_pose(t + self.column_offsets)  # (columns, 4, 4) world <- sensor
        world_dirs = np.matmul(self.directions, poses[:, :3, :3].transpose(0, 2, 1))
        origins = np.broadcast_to(poses[:, None, :3, 3], world_dirs.shape)
        rays = np.concatenate([origins, world_dirs], axis=-1).astype(np.float32)
        centre = poses[len(poses) // 2, :3, 3]
        static_near = self._near(self.static_boxes, centre)
        actor_near = self._near(self.scene.actor_boxes(t), centre)

        distance, intensity = self._cast_static(rays.reshape(-1, 6), static_near, centre)
        distance, intensity = distance.reshape(rays.shape[:2]), intensity.reshape(rays.shape[:2])
        n_actors = len(self.scene.actors)
        actor_hits = np.zeros(n_actors, dtype=np.int64)
        actor_rays = np.zeros(n_actors, dtype=np.int64)
        sector_boxes = self._actor_boxes(actor_near, t + self.sector_offsets)  # (sectors, near actors, 7)
        for sector in range(c.sectors):
            if not len(actor_near):
                break
            columns = np.flatnonzero(self.sector_of_column == sector)
            hit_t, hit_actor, crossed = self._cast_actors(rays[columns].reshape(-1, 6), sector_boxes[sector])
            hit_t, hit_actor = hit_t.reshape(len(columns), c.beams), hit_actor.reshape(len(columns), c.beams)
            first = hit_t < distance[columns]
            distance[columns] = np.where(first, hit_t, distance[columns])
            intensity[columns] = np.where(first, INTENSITY["actor"], intensity[columns])
            np.add.at(actor_hits, actor_near[hit_actor[first]], 1)
            actor_rays[actor_near] += crossed

        distance = distance + rng.normal(0.0, c.range_noise, distance.shape).astype(np.float32)
        keep = np.isfinite(distance) & (distance >= c.min_range) & (distance <= c.max_range)
        points = self.directions[keep] * distance[keep][:, None]
        noisy_intensity = np.clip(intensity[keep] + rng.normal(0.0, c.intensity_noise, int(keep.sum())), 0.0, 1.0)
        times = np.broadcast_to(self.column_offsets[:, None], keep.shape)[keep]
        return LidarScan(
            points=np.column_stack([points, noisy_intensity]).astype(np.float32),
            times=times.astype(np.float32),
            actor_hits=actor_hits,
            actor_rays=actor_rays,
        )

    def _near(self, boxes: np.ndarray, centre: np.ndarray) -> np.ndarray:
        """Indices of boxes that a ray of this revolution can reach (the ego moves < 5 m in it)."""
        reach = self.config.max_range + 5.0 + 0.5 * np.hypot(boxes[:, 3], boxes[:, 4])
        return np.flatnonzero(np.hypot(boxes[:, 0] - centre[0], boxes[:, 1] - centre[1]) <= reach)

    def _actor_boxes(self, indices: np.ndarray, times: np.ndarray) -> np.ndarray:
        """World boxes (len(times), len(indices), 7) of the given actors at each time."""
        return np.stack([self.scene.actor_boxes(float(t))[indices] for t in times])

    def _cast_static(self, rays: np.ndarray, static_idx: np.ndarray, centre: np.ndarray):
        """First hits on the ground and static boxes -> (distance or inf, surface intensity)."""
        scene = o3d.t.geometry.RaycastingScene()
        ground_id = scene.add_triangles(*_tensors(*self._ground(centre)))
        static_id = scene.add_triangles(*_tensors(*box_mesh(self.static_boxes[static_idx]))) if len(static_idx) else -2
        hit = scene.cast_rays(o3d.core.Tensor(rays))
        geometry = hit["geometry_ids"].numpy().astype(np.int64)
        box = hit["primitive_ids"].numpy().astype(np.int64) // _TRIANGLES_PER_BOX
        intensity = np.zeros(len(rays), dtype=np.float32)
        intensity[geometry == ground_id] = INTENSITY["ground"]
        on_static = geometry == static_id
        intensity[on_static] = self.static_intensity[static_idx[box[on_static]]]
        return hit["t_hit"].numpy(), intensity

    def _cast_actors(self, rays: np.ndarray, actors: np.ndarray):
        """Against the actor boxes alone -> (first-hit distance, index into `actors` of the first
        hit, rays crossing each actor within range: the unoccluded baseline for occlusion)."""
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(*_tensors(*box_mesh(actors)))
        tensor = o3d.core.Tensor(rays)
        hit = scene.cast_rays(tensor)
        first_box = hit["primitive_ids"].numpy().astype(np.int64) // _TRIANGLES_PER_BOX
        crossings = scene.list_intersections(tensor)
        ray_of_hit = np.repeat(np.arange(len(rays)), np.diff(crossings["ray_splits"].numpy()))
        box = crossings["primitive_ids"].numpy().astype(np.int64) // _TRIANGLES_PER_BOX
        within = crossings["t_hit"].numpy() <= self.config.max_range
        pairs = np.unique(ray_of_hit[within] * len(actors) + box[within])
        crossed = np.bincount(pairs % len(actors), minlength=len(actors))
        return hit["t_hit"].numpy(), first_box, crossed

    def _ground(self, centre: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The ground heightfield within range, on a grid anchored to the world (the same
        surface in every frame)."""
        cell = self.config.ground_cell
        half = int(math.ceil((self.config.max_range + 10.0) / cell))
        gx = (math.floor(centre[0] / cell) + np.arange(-half, half + 1)) * cell
        gy = (math.floor(centre[1] / cell) + np.arange(-half, half + 1)) * cell
        x, y = np.meshgrid(gx, gy, indexing="ij")
        z = self.scene.ground_z + self._vertex_height(x, y)
        vertices = np.stack([x, y, z], axis=-1).reshape(-1, 3)
        n = len(gx)
        i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
        a = (i * n + j).reshape(-1)
        b, c, d = a + n, a + n + 1, a + 1
        return vertices, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]).astype(np.uint32)

    def ground_height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Height (m) above `scene.ground_z` of the ground mesh at world (x, y): the vertex
        heights interpolated linearly within the mesh's triangles."""
        cell = self.config.ground_cell
        gx, gy = np.asarray(x, dtype=float) / cell, np.asarray(y, dtype=float) / cell
        i, j = np.floor(gx), np.floor(gy)
        fx, fy = gx - i, gy - j
        ha, hb = self._vertex_height(i * cell, j * cell), self._vertex_height((i + 1) * cell, j * cell)
        hc, hd = self._vertex_height((i + 1) * cell, (j + 1) * cell), self._vertex_height(i * cell, (j + 1) * cell)
        lower = fx >= fy  # triangle (a, b, c), else (a, c, d)
        return np.where(lower, ha + fx * (hb - ha) + fy * (hc - hb), ha + fy * (hd - ha) + fx * (hc - hd))

    def _vertex_height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Road roughness at the mesh vertices: a sum of random plane waves. A perfectly flat
        ground lets point-to-point ICP lock onto the LiDAR's own ring pattern, which real roads
        (camber, patches, kerbs, verges) break up."""
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        k = self._wave_vectors
        phase = (
            k[:, 0].reshape(-1, *([1] * x.ndim)) * x
            + k[:, 1].reshape(-1, *([1] * x.ndim)) * y
            + k[:, 2].reshape(-1, *([1] * x.ndim))
        )
        return self.config.ground_roughness * np.sqrt(2.0 / len(k)) * np.sin(phase).sum(axis=0)


def _tensors(vertices: np.ndarray, triangles: np.ndarray):
    return o3d.core.Tensor(np.ascontiguousarray(vertices, dtype=np.float32)), o3d.core.Tensor(
        np.ascontiguousarray(triangles, dtype=np.uint32)
    )


def write_sequence_scans(root, synth_config, seed: int, name: str, config: LidarConfig = LidarConfig()) -> int:
    """Write the scans of one `mot3d synth` sequence as DIR/velodyne/<name>/NNNNNN.bin plus
    NNNNNN.time.npy (pipeline/formats/velodyne.py). The scene is planned as
    `writer.synthesize` plans it (same config, duration and seed). Returns the points written."""
    times = synth_config.frame_times()
    scene = build_scene(replace(synth_config.scene, duration=float(times[-1])), seed)
    simulator = LidarSimulator(scene, config, seed)
    folder = Path(root) / "velodyne" / name
    total = 0
    for frame, t in enumerate(times):
        scan = simulator.scan(float(t))
        write_scan(folder / f"{frame:06d}.bin", scan.points, scan.times)
        total += len(scan.points)
    return total
