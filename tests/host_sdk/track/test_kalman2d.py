"""The batched 2D Kalman filter against the textbook 4x4 filter, and its consistency on data
drawn from its own model (white acceleration)."""

import numpy as np
import pytest

from host_sdk.track import KalmanModel, TrackError, init_state, predict, update


def textbook_step(x, P4, z, m: KalmanModel, dt):
    """One predict + update of the full 4-state filter, X(n+1) = F X(n) + G a(n)."""
    F1, G1 = m.F(dt), m.G(dt)
    F = np.kron(F1, np.eye(2))  # state [x, y, vx, vy]
    G = np.kron(G1[:, None], np.eye(2))  # (4, 2)
    Q = m.accel_noise ** 2 * G @ G.T
    H = np.hstack([np.eye(2), np.zeros((2, 2))])
    R = m.meas_noise ** 2 * np.eye(2)
    x = F @ x
    P4 = F @ P4 @ F.T + Q
    S = H @ P4 @ H.T + R
    K = P4 @ H.T @ np.linalg.inv(S)
    return x + K @ (z - H @ x), (np.eye(4) - K @ H) @ P4


def to4(p):
    """(3,) per-axis covariance -> (4, 4) for [x, y, vx, vy]."""
    return np.kron(np.array([[p[0], p[1]], [p[1], p[2]]]), np.eye(2))


def test_batched_filter_equals_textbook_filter():
    rng = np.random.default_rng(0)
    m = KalmanModel(dt=1 / 100, accel_noise=3000.0, meas_noise=0.2, init_speed=500.0)
    Z = rng.uniform(0, 1000, (5, 2))
    X, P = init_state(Z, m)
    ref = [(X[i].copy(), to4(P[i])) for i in range(5)]
    for step in range(20):
        dt = m.dt * (1 + 0.5 * (step % 3))  # uneven frame times too
        Z = Z + rng.normal(0, 3, Z.shape)
        X, P = predict(X, P, m, dt)
        X, P = update(X, P, Z, m)
        ref = [textbook_step(x, p4, z, m, dt) for (x, p4), z in zip(ref, Z)]
    for i in range(5):
        np.testing.assert_allclose(X[i], ref[i][0], rtol=1e-10, atol=1e-9)
        np.testing.assert_allclose(to4(P[i]), ref[i][1], rtol=1e-9, atol=1e-12)


def test_filter_is_consistent_on_its_own_model():
    """Normalised estimation error squared of position averages 2 (two axes) when the data follow the model."""
    rng = np.random.default_rng(1)
    m = KalmanModel(dt=1 / 120, accel_noise=2000.0, meas_noise=0.1)
    T, n = 400, 300
    g = m.G()
    truth = np.zeros((T, 4))
    truth[:, 2:] = rng.normal(0, 200, (T, 2))
    X, P = init_state(truth[:, :2] + rng.normal(0, m.meas_noise, (T, 2)), m)
    X[:, 2:] = truth[:, 2:] + rng.normal(0, m.init_speed, (T, 2))
    nees = []
    for k in range(n):
        a = rng.normal(0, m.accel_noise, (T, 2))
        truth[:, :2] += m.dt * truth[:, 2:] + g[0] * a
        truth[:, 2:] += g[1] * a
        X, P = predict(X, P, m)
        X, P = update(X, P, truth[:, :2] + rng.normal(0, m.meas_noise, (T, 2)), m)
        if k > 50:
            nees.append(np.sum((X[:, :2] - truth[:, :2]) ** 2, axis=1) / P[:, 0])
    assert abs(np.mean(nees) - 2.0) < 0.05


def test_model_matrices_are_the_seeds():
    m = KalmanModel(dt=0.01, accel_noise=10.0)
    np.testing.assert_allclose(m.F(), [[1, 0.01], [0, 1]])
    np.testing.assert_allclose(m.G(), [0.5e-4, 0.01])
    np.testing.assert_allclose(m.Q(), 100 * np.outer([0.5e-4, 0.01], [0.5e-4, 0.01]))


@pytest.mark.parametrize("kw", [{"dt": 0}, {"accel_noise": -1}, {"meas_noise": float("nan")}])
def test_bad_model_settings_get_a_clear_error(kw):
    with pytest.raises(TrackError, match="must be a positive number"):
        KalmanModel(**kw)
