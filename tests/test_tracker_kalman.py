"""The compiled Kalman steps agree with filterpy's KalmanFilter, which AB3DMOT uses."""

import numpy as np
from filterpy.kalman import KalmanFilter

from nodes.tracker import kalman


def ab3dmot_filter(z0):
    kf = KalmanFilter(dim_x=10, dim_z=7)
    kf.F = np.eye(10)
    kf.F[:3, 7:] = np.eye(3)
    kf.H = np.eye(7, 10)
    kf.P[7:, 7:] *= 1000.0
    kf.P *= 10.0
    kf.Q[7:, 7:] *= 0.01
    kf.x[:7] = z0.reshape(7, 1)
    return kf


def test_predict_and_update_match_filterpy():
    rng = np.random.default_rng(0)
    z0 = np.array([10.0, 2.0, -0.8, 0.3, 4.0, 1.8, 1.5])
    kf = ab3dmot_filter(z0)
    x = np.zeros((1, 10))
    x[0, :7] = z0
    P = kf.P.copy()[None]
    Q, R = kf.Q.copy(), kf.R.copy()
    for k in range(40):
        kf.predict()
        kalman.predict(x, P, Q)
        np.testing.assert_allclose(x[0], kf.x[:, 0], atol=1e-9)
        np.testing.assert_allclose(P[0], kf.P, rtol=1e-9, atol=1e-9)
        if k % 5 == 4:
            continue  # a missed detection: predict only
        z = z0 + np.array([0.4 * (k + 1), 0.1 * (k + 1), 0, 0, 0, 0, 0]) + rng.normal(0, 0.1, 7)
        kf.update(z)
        kalman.update(x, P, np.array([0]), z[None].copy(), R)
        np.testing.assert_allclose(x[0], kf.x[:, 0], atol=1e-9)
        np.testing.assert_allclose(P[0], kf.P, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(x[0, 7:9], [0.4, 0.1], atol=0.05)


def test_orientation_correction_cases():
    # within 90 deg: unchanged
    assert kalman.correct_orientation(0.1, 0.3) == (0.1, 0.3)
    # opposite heading: the track yaw turns by pi
    pre, obs = kalman.correct_orientation(0.1, 0.1 + np.pi - 0.05)
    assert min(abs(pre - (0.1 + np.pi)), abs(pre - (0.1 - np.pi))) < 1e-12
    assert abs(obs - pre) < np.pi / 2
    # across the +-pi seam: unwrapped by 2 pi so the difference is small
    pre, obs = kalman.correct_orientation(np.pi - 0.05, -np.pi + 0.05)
    assert abs(obs - pre) < 0.2


def test_update_of_some_tracks_matches_filterpys_matrix_formulas():
    """Several tracks, only some of them updated (rows), random covariances: each updated track as
    filterpy's formulas give it in numpy matrices (to rounding), the others untouched."""
    rng = np.random.default_rng(1)
    n = 6
    x = rng.normal(size=(n, 10))
    A = rng.normal(size=(n, 10, 10))
    P = A @ A.transpose(0, 2, 1) + np.eye(10)
    R = np.diag(rng.uniform(0.5, 2.0, 7))
    rows = np.array([4, 0, 2])
    z = x[rows, :7] + rng.normal(0, 0.3, (3, 7))
    z[:, 3] = [0.1, 3.0, -1.2]
    got_x, got_P = x.copy(), P.copy()
    kalman.update(got_x, got_P, rows, z.copy(), R)
    H = np.hstack([np.eye(7), np.zeros((7, 3))])
    for m, t in enumerate(rows):
        xt = x[t].copy()
        pre, obs = kalman.correct_orientation(xt[3], z[m, 3])
        xt[3] = pre
        S = H @ P[t] @ H.T + R
        K = P[t] @ H.T @ np.linalg.inv(S)
        y = z[m] - H @ xt
        y[3] = obs - pre
        want_x = xt + K @ y
        want_x[3] = kalman.wrap(want_x[3])
        I_KH = np.eye(10) - K @ H
        want_P = I_KH @ P[t] @ I_KH.T + K @ R @ K.T
        np.testing.assert_allclose(got_x[t], want_x, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(got_P[t], want_P, rtol=1e-12, atol=1e-12)
    untouched = [1, 3, 5]
    np.testing.assert_array_equal(got_x[untouched], x[untouched])
    np.testing.assert_array_equal(got_P[untouched], P[untouched])
