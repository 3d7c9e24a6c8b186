"""Odometry accuracy against a ground-truth trajectory: absolute trajectory error after a rigid
alignment, KITTI odometry drift, end-point error. Used by `mot3d bench ego` and `mot3d demo`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nodes.ego_motion.lie import rotation_angle

SEGMENT_LENGTHS = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)  # m, KITTI's odometry devkit
SEGMENT_START_STEP = 10  # frames between sub-trajectory starts, as the devkit


@dataclass
class TrajectoryMetrics:
    ate_rmse: float  # m, after a rigid alignment
    ate_max: float
    path_length: float  # m of the true trajectory
    segments: int  # KITTI sub-trajectories evaluated
    lengths: list  # their lengths (m) that fit in the run
    translation_percent: float  # KITTI drift: mean translation error / length
    rotation_deg_per_100m: float
    end_error: float  # m, last pose against the truth
    end_heading_deg: float


def trajectory_metrics(estimated, truth) -> TrajectoryMetrics:
    """ATE after a rigid (Horn) alignment, KITTI sub-trajectory drift and end-point error of
    poses world <- ego (sequences of 4x4, both starting at the identity)."""
    est, gt = np.asarray(estimated, float), np.asarray(truth, float)
    aligned = rigid_alignment(est[:, :3, 3], gt[:, :3, 3])
    errors = np.linalg.norm(aligned - gt[:, :3, 3], axis=1)
    steps = np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1)
    distance = np.concatenate([[0.0], np.cumsum(steps)])
    t_errors, r_errors, lengths = [], [], []
    for length in SEGMENT_LENGTHS:
        for start in range(0, len(gt), SEGMENT_START_STEP):
            end = int(np.searchsorted(distance, distance[start] + length))
            if end >= len(gt):
                break
            error = np.linalg.inv(np.linalg.inv(gt[start]) @ gt[end]) @ (np.linalg.inv(est[start]) @ est[end])
            t_errors.append(np.linalg.norm(error[:3, 3]) / length)
            r_errors.append(rotation_angle(error) / length)
            if length not in lengths:
                lengths.append(length)
    end = np.linalg.inv(gt[-1]) @ est[-1]
    return TrajectoryMetrics(
        ate_rmse=float(np.sqrt(np.mean(errors**2))),
        ate_max=float(errors.max()),
        path_length=float(distance[-1]),
        segments=len(t_errors),
        lengths=lengths,
        translation_percent=100.0 * float(np.mean(t_errors)) if t_errors else float("nan"),
        rotation_deg_per_100m=100.0 * float(np.degrees(np.mean(r_errors))) if r_errors else float("nan"),
        end_error=float(np.linalg.norm(end[:3, 3])),
        end_heading_deg=float(np.degrees(rotation_angle(end))),
    )


def rigid_alignment(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """`source` points moved by the rotation and translation that best fit them onto `target`
    (least squares, Horn / Kabsch)."""
    mu_s, mu_t = source.mean(axis=0), target.mean(axis=0)
    u, _, vt = np.linalg.svd((target - mu_t).T @ (source - mu_s))
    d = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    rotation = u @ d @ vt
    return (source - mu_s) @ rotation.T + mu_t


def describe(metrics: TrajectoryMetrics, target_drift_percent: float | None = None) -> list[str]:
    """The metrics as report lines: ATE, KITTI drift (when the run is long enough), end point."""
    target = f" (target <= {target_drift_percent} %)" if target_drift_percent is not None else ""
    lines = [
        f"absolute trajectory error (RMSE after rigid alignment): {metrics.ate_rmse:.3f} m, max {metrics.ate_max:.3f} m"
    ]
    if metrics.segments:
        lines.append(
            f"drift (KITTI metric over {metrics.segments} sub-trajectories of {', '.join(f'{L:.0f}' for L in metrics.lengths)} m): "
            f"translation {metrics.translation_percent:.3f} %{target}, rotation {metrics.rotation_deg_per_100m:.4f} deg/100 m"
        )
    else:
        lines.append("drift: the run is shorter than 100 m, no KITTI sub-trajectory")
    lines.append(
        f"end point: {metrics.end_error:.3f} m = {100 * metrics.end_error / metrics.path_length:.3f} % of the "
        f"{metrics.path_length:.0f} m path, heading {metrics.end_heading_deg:.3f} deg"
    )
    return lines
