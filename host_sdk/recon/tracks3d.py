"""3D marker tracks: the 2D tracker's constant-velocity Kalman model in 3D, Hungarian assignment.

Per axis the state is (position, velocity) in m and m/s; acceleration is white noise of
``accel_noise`` m/s² (``host_sdk.track.kalman2d``'s model: F = [[1, dt], [0, 1]], G = [dt²/2, dt],
Q = accel_noise² G Gᵀ, H = [1, 0], R = meas_noise²). The three axes share F, G, Q and an
isotropic R, so one 2x2 covariance (p_pp, p_pv, p_vv) per track serves all three, and a step is
a few array operations over every track at once.

Each frame's points are assigned to the predicted tracks by the optimal (Hungarian) assignment
on distance within a Mahalanobis gate; an unassigned point starts a track; a track coasts on its
prediction (``missed`` counts) and ends after ``max_missed`` frames without a point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from .errors import ReconError

__all__ = ["Track3DParams", "Tracker3D"]

_FORBIDDEN = 1e9


@dataclass(frozen=True)
class Track3DParams:
    """accel_noise m/s² (how hard a marker may speed up or turn); meas_noise m (a point's error);
    init_speed m/s (spread of a new track's unknown velocity); gate_m: largest distance from a
    prediction a point may be assigned at; gate_sigma: Mahalanobis gate; max_missed: frames a
    track coasts before it ends."""

    accel_noise: float = 60.0
    meas_noise: float = 0.0005
    init_speed: float = 3.0
    gate_m: float = 0.04
    gate_sigma: float = 6.0
    max_missed: int = 6

    def __post_init__(self) -> None:
        for name in ("accel_noise", "meas_noise", "init_speed", "gate_m", "gate_sigma"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ReconError(f"Track3DParams.{name} must be a positive number, got {v!r}")
        if int(self.max_missed) != self.max_missed or self.max_missed < 0:
            raise ReconError(f"Track3DParams.max_missed must be a whole number of frames >= 0, got {self.max_missed!r}")


class Tracker3D:
    """Tracks of 3D points. ``step(points (P, 3), dt) -> (P,) track id of each point``.

    ids (T,), X (T, 6) [x, y, z, vx, vy, vz], P (T, 3) per-axis (p_pp, p_pv, p_vv), missed (T,),
    age (T,) frames since birth.
    """

    def __init__(self, params: Track3DParams = Track3DParams()):
        self.params = params
        self.ids = np.zeros(0, np.int64)
        self.X = np.zeros((0, 6))
        self.P = np.zeros((0, 3))
        self.missed = np.zeros(0, np.int64)
        self.age = np.zeros(0, np.int64)
        self._next = 0

    def __len__(self) -> int:
        return len(self.ids)

    def _predict(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        X = self.X.copy()
        X[:, :3] += dt * X[:, 3:]
        p, q, r = self.P[:, 0], self.P[:, 1], self.P[:, 2]
        a2 = self.params.accel_noise ** 2
        g0, g1 = 0.5 * dt * dt, dt
        P = np.stack([p + 2 * dt * q + dt * dt * r + a2 * g0 * g0, q + dt * r + a2 * g0 * g1, r + a2 * g1 * g1], axis=1)
        return X, P

    def predicted(self, dt: float) -> np.ndarray:
        """(T, 3) m every track's position dt s ahead, without changing the tracks."""
        return self.X[:, :3] + dt * self.X[:, 3:]

    def step(self, points: np.ndarray, dt: float, hint: np.ndarray | None = None) -> np.ndarray:
        """Points (P, 3) m at dt s after the last step -> (P,) id of the track each point went to.

        hint (P,): the row of self.ids whose prediction found the point (correspondence's seed),
        -1 for none; a hinted pair within the gate is kept as it is, the rest assigned by Hungarian.
        """
        if not (np.isfinite(dt) and dt > 0):
            raise ReconError(f"Tracker3D.step: dt must be a positive number of seconds, got {dt!r}")
        Z = np.asarray(points, float).reshape(-1, 3)
        prm = self.params
        Xp, Pp = self._predict(dt)
        T, N = len(Xp), len(Z)
        track_of = np.full(N, -1, np.int64)  # row in the predicted tracks
        if T and N:
            S = Pp[:, 0] + prm.meas_noise ** 2  # innovation variance per axis
            d = np.linalg.norm(Z[None, :, :] - Xp[None, :, :3].transpose(1, 0, 2), axis=2)  # (T, N)
            ok = (d <= prm.gate_m) & (d * d <= prm.gate_sigma ** 2 * S[:, None])
            if hint is not None:
                hint = np.asarray(hint, np.int64)
                h = np.flatnonzero((hint >= 0) & (hint < T))
                h = h[ok[hint[h], h]]
                track_of[h] = hint[h]
                ok[hint[h], :] = False
                ok[:, h] = False
            rows, cols = np.nonzero(ok.any(axis=1))[0], np.nonzero(ok.any(axis=0))[0]
            if len(rows) and len(cols):
                cost = np.where(ok[np.ix_(rows, cols)], d[np.ix_(rows, cols)], _FORBIDDEN)
                r, c = linear_sum_assignment(cost)
                keep = cost[r, c] < _FORBIDDEN
                track_of[cols[c[keep]]] = rows[r[keep]]
        # update the assigned tracks (Kalman gain per axis, shared by x, y, z)
        X, P = Xp, Pp
        hit = np.zeros(T, bool)
        m = track_of >= 0
        if m.any():
            rows = track_of[m]
            hit[rows] = True
            p, q, r = P[rows, 0], P[rows, 1], P[rows, 2]
            s = p + prm.meas_noise ** 2
            k0, k1 = p / s, q / s
            inn = Z[m] - X[rows, :3]
            X[rows, :3] += k0[:, None] * inn
            X[rows, 3:] += k1[:, None] * inn
            P[rows] = np.stack([(1 - k0) * p, (1 - k0) * q, r - k1 * q], axis=1)
        missed = np.where(hit, 0, self.missed + 1)
        alive = missed <= prm.max_missed
        # births
        new = np.flatnonzero(~m)
        ids_new = self._next + np.arange(len(new))
        self._next += len(new)
        Xn = np.concatenate([Z[new], np.zeros((len(new), 3))], axis=1)
        Pn = np.tile([prm.meas_noise ** 2, 0.0, prm.init_speed ** 2], (len(new), 1))
        out = np.empty(N, np.int64)
        out[m] = self.ids[track_of[m]]
        out[new] = ids_new
        self.ids = np.concatenate([self.ids[alive], ids_new])
        self.X = np.concatenate([X[alive], Xn])
        self.P = np.concatenate([P[alive], Pn])
        self.missed = np.concatenate([missed[alive], np.zeros(len(new), np.int64)])
        self.age = np.concatenate([self.age[alive] + 1, np.zeros(len(new), np.int64)])
        return out

    def row(self, track_id: int) -> int:
        """Row of a live track id, -1 if it ended."""
        r = np.flatnonzero(self.ids == track_id)
        return int(r[0]) if len(r) else -1
