"""SE(3) exponential and logarithm (twist = (omega, v): rotation vector, then translation part),
and moving many points along fractions of one twist at once (for deskewing)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from scipy.spatial.transform import Rotation


def _series(theta: np.ndarray):
    """(sin t)/t, (1 - cos t)/t^2, (t - sin t)/t^3, with their Taylor limits near t = 0."""
    theta = np.asarray(theta, dtype=float)
    small = theta < 1e-4
    t = np.where(small, 1.0, theta)
    t2 = t * t
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(t) / t)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(t)) / t2)
    c = np.where(small, 1.0 / 6.0 - theta**2 / 120.0, (t - np.sin(t)) / (t2 * t))
    return a, b, c


def se3_log(pose: np.ndarray) -> np.ndarray:
    """4x4 rigid transform -> twist (6,)."""
    omega = Rotation.from_matrix(pose[:3, :3]).as_rotvec()
    theta = float(np.linalg.norm(omega))
    _, b, c = _series(theta)
    w = _hat(omega)
    # V = I + b W + c W^2; invert it explicitly (3x3)
    v = np.linalg.solve(np.eye(3) + b * w + c * w @ w, pose[:3, 3])
    return np.concatenate([omega, v])


def se3_exp(twist: np.ndarray) -> np.ndarray:
    twist = np.asarray(twist, dtype=float)
    omega, v = twist[:3], twist[3:]
    theta = float(np.linalg.norm(omega))
    _, b, c = _series(theta)
    w = _hat(omega)
    out = np.eye(4)
    out[:3, :3] = Rotation.from_rotvec(omega).as_matrix()
    out[:3, 3] = (np.eye(3) + b * w + c * w @ w) @ v
    return out


def apply_twist_fractions(points: np.ndarray, fractions: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """exp(fractions[i] * twist) applied to points[i], for all points at once (N, 3)."""
    twist = np.asarray(twist, dtype=np.float64)
    return _twist_fractions(
        np.ascontiguousarray(points, dtype=np.float64),
        np.ascontiguousarray(fractions, dtype=np.float64),
        twist[:3].copy(),
        twist[3:].copy(),
    )


@njit(cache=True)
def _twist_fractions(points, fractions, omega, v):
    out = np.empty_like(points)
    for i in range(points.shape[0]):
        s = fractions[i]
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        fx, fy, fz = s * omega[0], s * omega[1], s * omega[2]  # phi = s omega
        ux, uy, uz = s * v[0], s * v[1], s * v[2]  # u = s v
        theta = math.sqrt(fx * fx + fy * fy + fz * fz)
        if theta < 1e-4:
            a, b, c = 1.0 - theta * theta / 6.0, 0.5 - theta * theta / 24.0, 1.0 / 6.0 - theta * theta / 120.0
        else:
            a = math.sin(theta) / theta
            b = (1.0 - math.cos(theta)) / (theta * theta)
            c = (theta - math.sin(theta)) / (theta * theta * theta)
        # R p = p + a (phi x p) + b (phi x (phi x p)); V u = u + b (phi x u) + c (phi x (phi x u))
        cpx, cpy, cpz = fy * pz - fz * py, fz * px - fx * pz, fx * py - fy * px
        ccpx, ccpy, ccpz = fy * cpz - fz * cpy, fz * cpx - fx * cpz, fx * cpy - fy * cpx
        cux, cuy, cuz = fy * uz - fz * uy, fz * ux - fx * uz, fx * uy - fy * ux
        ccux, ccuy, ccuz = fy * cuz - fz * cuy, fz * cux - fx * cuz, fx * cuy - fy * cux
        out[i, 0] = px + a * cpx + b * ccpx + ux + b * cux + c * ccux
        out[i, 1] = py + a * cpy + b * ccpy + uy + b * cuy + c * ccuy
        out[i, 2] = pz + a * cpz + b * ccpz + uz + b * cuz + c * ccuz
    return out


def orthonormalize(pose: np.ndarray) -> np.ndarray:
    """The nearest proper rigid transform (SVD of the rotation block)."""
    u, _, vt = np.linalg.svd(pose[:3, :3])
    out = np.array(pose, dtype=float, copy=True)
    out[:3, :3] = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
    out[3] = (0.0, 0.0, 0.0, 1.0)
    return out


def rotation_angle(pose: np.ndarray) -> float:
    """Rotation angle (radians) of a rigid transform."""
    return float(np.arccos(np.clip((np.trace(pose[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)))


def _hat(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
