"""KITTI velodyne scans: `NNNNNN.bin` (N x 4 float32: x y z intensity, sensor frame) and the
per-point capture times mot3d writes next to them.

Times sidecar: `NNNNNN.time.npy`, a float32 array (N,) of seconds relative to the frame's
timestamp, which is when the spinning sensor faces forward (+x), as in KITTI, where the camera
is triggered then. A scan without a sidecar (the KITTI download) gets its times from each
point's azimuth (`azimuth_times`).
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

from pipeline.errors import InputError
from pipeline.formats import kitti

SCAN_PERIOD = 0.1  # s, one revolution of a 10 Hz spinning LiDAR


def times_path(bin_path: str | os.PathLike) -> Path:
    bin_path = Path(bin_path)
    return bin_path.with_name(bin_path.stem + ".time.npy")


def azimuth_times(points: np.ndarray, period: float = SCAN_PERIOD) -> np.ndarray:
    """Capture times (s, relative to the forward-facing instant) of a clockwise sweep that starts
    and ends behind the sensor: azimuth +pi at -period/2, 0 at 0, -pi at +period/2."""
    azimuth = np.arctan2(points[:, 1], points[:, 0])
    return (-azimuth / (2.0 * np.pi) * period).astype(np.float32)


def read_scan(path: str | os.PathLike, period: float = SCAN_PERIOD) -> tuple[np.ndarray, np.ndarray]:
    """A velodyne scan -> (points (N, 4) float32, times (N,) float32 s). Times come from the
    `.time.npy` sidecar when there is one, else from the azimuth."""
    path = str(path)
    try:
        raw = np.fromfile(path, dtype=np.float32)
    except OSError as exc:
        raise InputError(f"cannot read velodyne scan: {exc.strerror}", path) from None
    if raw.size % 4:
        raise InputError(
            f"a velodyne scan holds N x 4 float32 (x y z intensity); {raw.size * 4} bytes is not a multiple of 16", path
        )
    points = raw.reshape(-1, 4)
    sidecar = times_path(path)
    if not sidecar.is_file():
        return points, azimuth_times(points, period)
    try:
        times = np.load(sidecar, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot read point times: {exc}", str(sidecar)) from None
    if times.shape != (len(points),):
        raise InputError(f"point times have shape {times.shape}, the scan has {len(points)} points", str(sidecar))
    return points, times.astype(np.float32, copy=False)


def write_scan(path: str | os.PathLike, points: np.ndarray, times: np.ndarray) -> None:
    """Write the scan and its times sidecar, each whole or not at all."""
    path = Path(path)
    points = np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 4)
    times = np.ascontiguousarray(times, dtype=np.float32).reshape(-1)
    if len(times) != len(points):
        raise ValueError(f"{len(points)} points but {len(times)} times")
    kitti.write_bytes_atomic(path, points.tobytes())
    buffer = io.BytesIO()
    np.save(buffer, times, allow_pickle=False)
    kitti.write_bytes_atomic(times_path(path), buffer.getvalue())
