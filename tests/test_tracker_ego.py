import numpy as np

from nodes.tracker.ego import EgoPoseChain


def pose(x, yaw):
    T = np.eye(4)
    T[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    T[0, 3] = x
    return T


def test_reliable_poses_pass_through_as_relative_motion():
    chain = EgoPoseChain()
    truth = [pose(1.0 * k, 0.02 * k) for k in range(6)]
    out = [chain(p, True) for p in truth]
    for a, b in zip(out, truth):
        np.testing.assert_allclose(a, b, atol=1e-12)


def test_unreliable_stretch_is_bridged_at_constant_velocity_and_drift_is_not_followed():
    chain = EgoPoseChain()
    truth = [pose(1.0 * k, 0.0) for k in range(8)]
    drifted = [p.copy() for p in truth]
    for k in (3, 4):
        drifted[k][1, 3] += 5.0  # the odometry scatters while degenerate...
    for k in (5, 6, 7):
        drifted[k][1, 3] += 7.0  # ...and comes back in a shifted world
    reliable = [True, True, True, False, False, True, True, True]
    out = [chain(p, r) for p, r in zip(drifted, reliable)]
    # the chain keeps moving 1 m per frame along x, and never jumps sideways
    for k, T in enumerate(out):
        np.testing.assert_allclose(T[:3, 3], [float(k), 0.0, 0.0], atol=1e-12)
    assert chain.unreliable_frames == 2


def test_nothing_before_the_first_reliable_pose():
    chain = EgoPoseChain()
    assert chain(pose(0, 0), False) is None
    np.testing.assert_allclose(chain(pose(1, 0), True), pose(1, 0))
