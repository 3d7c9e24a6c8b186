"""Compiled constant-velocity Kalman filter steps over all tracks of a tracker at once.

State `x y z yaw l w h vx vy vz` (velocities per frame), measurement the first 7 entries.
The arithmetic is filterpy's (`KalmanFilter.predict` / `update` with the Joseph-form covariance
update), as AB3DMOT uses it, so estimates agree with it to rounding error.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

STATE_DIM, MEAS_DIM = 10, 7


@njit(cache=True)
def wrap(a: float) -> float:
    """[-pi, pi) for angles within one turn of that range (AB3DMOT's within_range)."""
    if a >= math.pi:
        a -= 2.0 * math.pi
    if a < -math.pi:
        a += 2.0 * math.pi
    return a


def wrap_half_turn(a: np.ndarray) -> np.ndarray:
    """Angles to [-pi/2, pi/2): a box's heading is known up to a half turn (the default mode's
    yaw residual, and the noise fitted to it from labels: `mot3d tune`)."""
    return (a + np.pi / 2) % np.pi - np.pi / 2


@njit(cache=True)
def correct_orientation(theta_pre: float, theta_obs: float) -> tuple:
    """Move the track yaw by pi and/or 2 pi to within 90 deg of the detection's yaw."""
    pre, obs = wrap(theta_pre), wrap(theta_obs)
    diff = abs(obs - pre)
    if math.pi / 2.0 < diff < math.pi * 3.0 / 2.0:
        pre = wrap(pre + math.pi)
    if abs(obs - pre) >= math.pi * 3.0 / 2.0:
        pre = pre + 2.0 * math.pi if obs > 0 else pre - 2.0 * math.pi
    return pre, obs


@njit(cache=True)
def predict(x, P, Q):
    """x <- F x, P <- F P F^T + Q for the constant-velocity F, in place, yaw wrapped."""
    n = x.shape[0]
    for t in range(n):
        for k in range(3):
            x[t, k] += x[t, 7 + k]
        x[t, 3] = wrap(x[t, 3])
        p = P[t]
        # F P F^T with F = I + E, E[k, 7 + k] = 1 for k < 3
        for i in range(3):
            for j in range(STATE_DIM):
                p[i, j] += p[i + 7, j]
        for i in range(STATE_DIM):
            for j in range(3):
                p[i, j] += p[i, j + 7]
        for i in range(STATE_DIM):
            for j in range(STATE_DIM):
                p[i, j] += Q[i, j]


@njit(cache=True)
def update(x, P, rows, z, R, turn_detection=False):
    """Kalman update of tracks `rows` with measurements `z` (one row each), in place, with
    AB3DMOT's orientation correction before (or, `turn_detection`, the same correction with the
    roles swapped: the detection's yaw turned to within 90 deg of the track's, whose heading
    stays through a detector's half-turn flips) and the yaw wrapped after. filterpy's formulas
    (gain from the inverse of S = H P H^T + R, Joseph-form covariance) in plain loops: without
    the BLAS and LAPACK calls and their temporaries, 1.5 us per track instead of 3.4 us with
    matrix products, whose sums run in another order (the result files of the whole train split
    were byte-identical with either, in both modes and with both ego settings)."""
    n_state, n_meas = STATE_DIM, MEAS_DIM
    S = np.empty((n_meas, n_meas))
    S_inv = np.empty((n_meas, n_meas))
    K = np.empty((n_state, n_meas))
    A = np.empty((n_state, n_state))
    AP = np.empty((n_state, n_state))
    KR = np.empty((n_state, n_meas))
    y = np.empty(n_meas)
    for m in range(rows.shape[0]):
        t = rows[m]
        if turn_detection:
            obs, pre = correct_orientation(z[m, 3], x[t, 3])
        else:
            pre, obs = correct_orientation(x[t, 3], z[m, 3])
        x[t, 3] = pre
        p = P[t]
        for i in range(n_meas):
            for j in range(n_meas):
                S[i, j] = p[i, j] + R[i, j]
        _invert(S, S_inv)
        _product(p, S_inv, K, n_meas)  # K = P H^T S^-1
        for k in range(n_meas):
            y[k] = z[m, k] - x[t, k]
        y[3] = obs - x[t, 3]
        for i in range(n_state):
            acc = 0.0
            for k in range(n_meas):
                acc += K[i, k] * y[k]
            x[t, i] += acc
        for i in range(n_state):  # A = I - K H
            for j in range(n_state):
                A[i, j] = (1.0 if i == j else 0.0) - (K[i, j] if j < n_meas else 0.0)
        _product(A, p, AP, n_state)
        _product(K, R, KR, n_meas)
        for i in range(n_state):  # P <- (A P) A^T + (K R) K^T
            for j in range(n_state):
                acc = 0.0
                for k in range(n_state):
                    acc += AP[i, k] * A[j, k]
                for k in range(n_meas):
                    acc += KR[i, k] * K[j, k]
                p[i, j] = acc
        x[t, 3] = wrap(x[t, 3])


@njit(cache=True)
def _product(a, b, out, inner):
    """out <- a[:, :inner] @ b[:inner, :], each entry summed in order k = 0, 1, ..."""
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            acc = 0.0
            for k in range(inner):
                acc += a[i, k] * b[k, j]
            out[i, j] = acc


@njit(cache=True)
def _invert(S, out):
    """out <- S^-1 by Gauss-Jordan elimination with partial pivoting (S is left changed)."""
    n = S.shape[0]
    for i in range(n):
        for j in range(n):
            out[i, j] = 1.0 if i == j else 0.0
    for c in range(n):
        pivot = c
        for r in range(c + 1, n):
            if abs(S[r, c]) > abs(S[pivot, c]):
                pivot = r
        if pivot != c:
            for j in range(n):
                S[c, j], S[pivot, j] = S[pivot, j], S[c, j]
                out[c, j], out[pivot, j] = out[pivot, j], out[c, j]
        d = S[c, c]
        for j in range(n):
            S[c, j] /= d
            out[c, j] /= d
        for r in range(n):
            if r != c:
                f = S[r, c]
                if f != 0.0:
                    for j in range(n):
                        S[r, j] -= f * S[c, j]
                        out[r, j] -= f * out[c, j]


@njit(cache=True)
def move_states(x, P, delta):
    """Express every track in a new frame, in place: `delta` (4x4 rigid, new <- old) applied to
    position, velocity and heading, and P <- J P J^T with J rotating the position and velocity."""
    R = delta[:3, :3]
    for t in range(x.shape[0]):
        p0, p1, p2 = x[t, 0], x[t, 1], x[t, 2]
        v0, v1, v2 = x[t, 7], x[t, 8], x[t, 9]
        for i in range(3):
            x[t, i] = R[i, 0] * p0 + R[i, 1] * p1 + R[i, 2] * p2 + delta[i, 3]
            x[t, 7 + i] = R[i, 0] * v0 + R[i, 1] * v1 + R[i, 2] * v2
        c, s = math.cos(x[t, 3]), math.sin(x[t, 3])
        x[t, 3] = math.atan2(R[1, 0] * c + R[1, 1] * s, R[0, 0] * c + R[0, 1] * s)
        p = P[t]
        tmp = np.empty((STATE_DIM, STATE_DIM))
        for blk in (0, 7):  # rows: J P
            for j in range(STATE_DIM):
                a0, a1, a2 = p[blk, j], p[blk + 1, j], p[blk + 2, j]
                for i in range(3):
                    tmp[blk + i, j] = R[i, 0] * a0 + R[i, 1] * a1 + R[i, 2] * a2
        for i in range(3, 7):
            for j in range(STATE_DIM):
                tmp[i, j] = p[i, j]
        for blk in (0, 7):  # columns: (J P) J^T
            for i in range(STATE_DIM):
                a0, a1, a2 = tmp[i, blk], tmp[i, blk + 1], tmp[i, blk + 2]
                for j in range(3):
                    tmp[i, blk + j] = R[j, 0] * a0 + R[j, 1] * a1 + R[j, 2] * a2
        for i in range(STATE_DIM):
            for j in range(STATE_DIM):
                p[i, j] = tmp[i, j]


@njit(cache=True)
def boxes_from_states(x):
    """State rows `x y z_bottom yaw l w h ...` -> box rows `x y z l w h yaw` (z = centre)."""
    out = np.empty((x.shape[0], 7))
    for i in range(x.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = x[i, 0], x[i, 1], x[i, 2] + x[i, 6] / 2.0
        out[i, 3], out[i, 4], out[i, 5], out[i, 6] = x[i, 4], x[i, 5], x[i, 6], x[i, 3]
    return out


@njit(cache=True)
def measurements_from_boxes(boxes):
    """Box rows `x y z l w h yaw` -> measurement rows `x y z_bottom yaw l w h`."""
    out = np.empty((boxes.shape[0], MEAS_DIM))
    for i in range(boxes.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = boxes[i, 0], boxes[i, 1], boxes[i, 2] - boxes[i, 5] / 2.0
        out[i, 3], out[i, 4], out[i, 5], out[i, 6] = boxes[i, 6], boxes[i, 3], boxes[i, 4], boxes[i, 5]
    return out
