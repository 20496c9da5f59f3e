"""The seed's 2D Kalman model, batched over tracks: ``X(n+1) = F X(n) + G a(n)``.

Per image axis the state is (position, velocity) in px and px/s, and the acceleration a(n) is
white noise of standard deviation ``accel_noise`` px/s², the one level the user sets (how hard
markers may speed up or turn between frames):

    F = [[1, dt], [0, 1]],   G = [dt²/2, dt],   Q = accel_noise² G Gᵀ,   H = [1, 0],   R = meas_noise².

x and y share F, G, Q and an isotropic R, so one 2x2 covariance serves both axes of a track:
it is kept as three numbers (p_pp, p_pv, p_vv) per track and every step is a few array
operations over all tracks at once (no loop over markers). Tracker2D runs the same algebra
per track in compiled code (host_sdk.track.kernels), held to these functions by the tests.

Shapes: X (T, 4) as [x, y, vx, vy]; P (T, 3); Z (T, 2).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from firmware_proto.errors import MocapRigError

__all__ = ["KalmanModel", "TrackError", "init_state", "predict", "update", "innovation_variance"]


class TrackError(MocapRigError, ValueError):
    """Tracking input or settings that cannot work; the message says what to change."""


@dataclass(frozen=True)
class KalmanModel:
    """dt s between frames; accel_noise px/s² (a(n)'s level); meas_noise px (a centroid's error);
    init_speed px/s (spread of a new track's unknown velocity)."""

    dt: float = 1 / 120
    accel_noise: float = 8000.0
    meas_noise: float = 0.1
    init_speed: float = 600.0

    def __post_init__(self) -> None:
        for name in ("dt", "accel_noise", "meas_noise", "init_speed"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise TrackError(f"KalmanModel.{name} must be a positive number, got {v!r}")

    def F(self, dt: float | None = None) -> np.ndarray:
        """dt s (default self.dt) -> (2, 2) state transition [[1, dt], [0, 1]] of (position, velocity)."""
        d = self.dt if dt is None else dt
        return np.array([[1.0, d], [0.0, 1.0]])

    def G(self, dt: float | None = None) -> np.ndarray:
        """dt s (default self.dt) -> (2,) acceleration input [dt²/2, dt]: px and px/s per px/s²."""
        d = self.dt if dt is None else dt
        return np.array([0.5 * d * d, d])

    def Q(self, dt: float | None = None) -> np.ndarray:
        """dt s (default self.dt) -> (2, 2) process noise accel_noise² G Gᵀ (px², px²/s, px²/s²)."""
        g = self.G(dt)
        return self.accel_noise ** 2 * np.outer(g, g)


def init_state(Z: np.ndarray, model: KalmanModel) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) first positions -> X (N, 4) at rest, P (N, 3) = (meas_noise², 0, init_speed²)."""
    Z = np.asarray(Z, float).reshape(-1, 2)
    X = np.concatenate([Z, np.zeros_like(Z)], axis=1)
    P = np.empty((len(Z), 3))
    P[:] = (model.meas_noise ** 2, 0.0, model.init_speed ** 2)
    return X, P


def predict(X: np.ndarray, P: np.ndarray, model: KalmanModel, dt: float | None = None
            ) -> tuple[np.ndarray, np.ndarray]:
    """X (T, 4), P (T, 3) -> one step ahead: X = F X, P = F P Fᵀ + Q (new arrays)."""
    d = model.dt if dt is None else float(dt)
    A, q = _propagation(model, d)
    Xn = X.copy()
    Xn[:, :2] += d * X[:, 2:]
    Pn = P @ A
    Pn += q
    return Xn, Pn


@functools.lru_cache(maxsize=64)
def _propagation(model: KalmanModel, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(3, 3) A with (p_pp, p_pv, p_vv) @ A the entries of F P Fᵀ, and (3,) the entries of Q."""
    A = np.array([[1.0, 0.0, 0.0], [2 * dt, 1.0, 0.0], [dt * dt, dt, 1.0]])
    Q = model.Q(dt)
    return A, np.array([Q[0, 0], Q[0, 1], Q[1, 1]])


def innovation_variance(P: np.ndarray, model: KalmanModel) -> np.ndarray:
    """P (T, 3) -> (T,) S = H P Hᵀ + R, px² per axis."""
    return P[:, 0] + model.meas_noise ** 2


def update(X: np.ndarray, P: np.ndarray, Z: np.ndarray, model: KalmanModel) -> tuple[np.ndarray, np.ndarray]:
    """X (T, 4), P (T, 3), measured positions Z (T, 2) -> the filtered X, P (new arrays)."""
    S = innovation_variance(P, model)
    k_p, k_v = P[:, 0] / S, P[:, 1] / S
    nu = Z - X[:, :2]
    Xn = X.copy()
    Xn[:, :2] += k_p[:, None] * nu
    Xn[:, 2:] += k_v[:, None] * nu
    pp, pv, vv = P[:, 0], P[:, 1], P[:, 2]
    Pn = np.stack([pp - k_p * pp, pv - k_p * pv, vv - k_v * pv], axis=1)
    return Xn, Pn
