"""Bundle adjustment: camera extrinsics (Rodrigues + t), optionally intrinsics (f, cx, cy, k1, k2),
and 3D points in groups (wand frames) with within-group distance constraints (the wand's lengths).

Both methods minimise the same robust cost, sum f_scale^2 rho((r / f_scale)^2) over reprojection
residuals (px) and weighted distance residuals, with scipy's least_squares ('trf', x_scale='jac').
Projection derivatives are analytic (project_with_jacobian: OpenCV's model and cv2.projectPoints'
Jacobian, in numpy; a point's block is d/dt @ R).

- method='reduced' (default): the points are eliminated, as the Schur complement does in every
  production bundle adjuster. Each evaluation solves every group's points for the current cameras
  (vectorised IRLS Gauss-Newton on the robust cost, 3M unknowns per group, warm-started from the last
  solution moved by d points / d cameras), then forms the reduced camera system and hands it to
  least_squares compressed to n + 1 rows (n camera parameters): residuals whose squared norm is
  the robust cost, whose gradient is the reduced gradient and whose Gauss-Newton model is the
  Schur complement with IRLS weights. The robust loss is thus applied inside (least_squares itself
  runs with loss='linear' on the compressed rows). At the inner optimum the gradient is the full
  problem's (envelope theorem), so it reaches the full method's minimum.
- method='full': every camera and point parameter in one sparse problem, least_squares' own robust
  loss, LSMR steps. A reprojection row touches its camera's parameters and its point; a distance
  row its two points. The Jacobian is assembled straight into CSR (jac='analytic') or left to
  grouped finite differences over the same jac_sparsity (jac='2-point'). The reference the
  reduced method is tested against; many times slower (benchmarks/bench_bundle_adjustment.py).

Gauge: the cameras in fixed_cameras keep their extrinsics; with one fixed camera the scale must
come from distance constraints (as the wand gives), or a second camera must be fixed.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from typing import Callable, Sequence

import numpy as np
import scipy.sparse as sp
from scipy.optimize import least_squares

from .camera import CameraModel
from .errors import CalibrationError

__all__ = ["BundleResult", "Progress", "bundle_adjust", "N_INTRINSICS"]

log = logging.getLogger(__name__)

N_INTRINSICS = 5  # f (aspect kept), cx, cy, k1, k2

# progress(what, done, total): what long work is doing and how far through it (host_sdk.cli.progress draws it)
Progress = Callable[[str, int, int], None]


@dataclass
class BundleResult:
    """cameras: refined models; points (G, M, 3) (NaN: not solvable); residuals (C, G, M) px
    (NaN unobserved); rms px over all observations (norm of the 2D error); per_camera_rms (C,) px;
    nfev, njev; cost (least_squares' robust cost); message."""

    cameras: list[CameraModel]
    points: np.ndarray
    residuals: np.ndarray
    rms: float
    per_camera_rms: np.ndarray
    nfev: int
    njev: int
    cost: float
    message: str


def project_with_jacobian(X: np.ndarray, rvec: np.ndarray, t: np.ndarray, K: np.ndarray, dist: np.ndarray,
                          want_camera: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(n, 3) points -> pixels (n, 2), d/dX (n, 2, 3), d/dcamera (n, 2, 15) or None.

    OpenCV's model and cv2.projectPoints' Jacobian columns (rvec 3, t 3, fx, fy, cx, cy, k1, k2, p1,
    p2, k3), in numpy: several times faster than the C call for the thousands of points per camera
    here, where the inner point solve needs only d/dX. Tested against cv2.projectPoints.
    """
    import cv2

    R, dR = cv2.Rodrigues(np.asarray(rvec, float))                     # dR: (3, 9) d R.ravel() / d rvec
    k1, k2, p1, p2, k3 = dist
    fx, s, fy = K[0, 0], K[0, 1], K[1, 1]
    xc = X @ R.T + t
    iz = 1.0 / xc[:, 2]
    xn, yn = xc[:, 0] * iz, xc[:, 1] * iz
    r2 = xn * xn + yn * yn
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = xn * radial + 2 * p1 * xn * yn + p2 * (r2 + 2 * xn * xn)
    yd = yn * radial + p1 * (r2 + 2 * yn * yn) + 2 * p2 * xn * yn
    uv = np.stack([fx * xd + s * yd + K[0, 2], fy * yd + K[1, 2]], axis=1)
    dr = 2 * (k1 + r2 * (2 * k2 + 3 * k3 * r2))                         # d radial / d r2, times 2
    dxx = radial + dr * xn * xn + 2 * p1 * yn + 6 * p2 * xn
    dxy = dr * xn * yn + 2 * p1 * xn + 2 * p2 * yn
    dyy = radial + dr * yn * yn + 6 * p1 * yn + 2 * p2 * xn
    # d uv / d (xn, yn) = [[fx, s], [0, fy]] @ d (xd, yd) / d (xn, yn); then d (xn, yn) / d xc
    a11, a12 = fx * dxx + s * dxy, fx * dxy + s * dyy
    a21, a22 = fy * dxy, fy * dyy
    D = np.empty((len(X), 2, 3))
    D[:, 0, 0], D[:, 0, 1], D[:, 0, 2] = a11 * iz, a12 * iz, -(a11 * xn + a12 * yn) * iz
    D[:, 1, 0], D[:, 1, 1], D[:, 1, 2] = a21 * iz, a22 * iz, -(a21 * xn + a22 * yn) * iz
    dX = D @ R
    if not want_camera:
        return uv, dX, None
    J = np.zeros((len(X), 2, 15))
    dxc_dr = np.einsum("kij,nj->nik", dR.reshape(3, 3, 3), X)          # (n, 3 xc, 3 rvec)
    J[:, :, 0:3] = D @ dxc_dr
    J[:, :, 3:6] = D
    J[:, 0, 6], J[:, 1, 7] = xd, yd
    J[:, 0, 8], J[:, 1, 9] = 1.0, 1.0
    ddist = np.stack([xn * r2, xn * r2 * r2, 2 * xn * yn, r2 + 2 * xn * xn, xn * r2 ** 3,
                      yn * r2, yn * r2 * r2, r2 + 2 * yn * yn, 2 * xn * yn, yn * r2 ** 3], axis=1)
    J[:, 0, 10:15] = fx * ddist[:, :5] + s * ddist[:, 5:]
    J[:, 1, 10:15] = fy * ddist[:, 5:]
    return uv, dX, J


class _Cams:
    """Where each camera's parameters sit in x, and how to read them back."""

    def __init__(self, cameras: Sequence[CameraModel], fixed: set[int], refine_intrinsics: bool):
        import cv2

        self.cameras = list(cameras)
        self.ext_col: list[int | None] = []
        self.intr_col: list[int | None] = []
        col = 0
        for c in range(len(cameras)):
            self.ext_col.append(None if c in fixed else col)
            col += 0 if c in fixed else 6
        for c in range(len(cameras)):
            self.intr_col.append(col if refine_intrinsics else None)
            col += N_INTRINSICS if refine_intrinsics else 0
        self.n = col
        self.rvec0 = [cv2.Rodrigues(cam.R)[0].ravel() for cam in cameras]

    def cols(self, c: int) -> np.ndarray:
        out = []
        if self.ext_col[c] is not None:
            out += range(self.ext_col[c], self.ext_col[c] + 6)
        if self.intr_col[c] is not None:
            out += range(self.intr_col[c], self.intr_col[c] + N_INTRINSICS)
        return np.array(out, int)

    def pack(self) -> np.ndarray:
        x = np.zeros(self.n)
        for c, cam in enumerate(self.cameras):
            if self.ext_col[c] is not None:
                x[self.ext_col[c]:self.ext_col[c] + 6] = np.r_[self.rvec0[c], cam.t]
            if self.intr_col[c] is not None:
                x[self.intr_col[c]:self.intr_col[c] + N_INTRINSICS] = [cam.K[0, 0], cam.K[0, 2], cam.K[1, 2],
                                                                       cam.dist[0], cam.dist[1]]
        return x

    def unpack(self, x: np.ndarray, c: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """-> rvec (3,), t (3,), K (3, 3), dist (5,) of camera c at x."""
        cam = self.cameras[c]
        if self.ext_col[c] is not None:
            rvec, t = x[self.ext_col[c]:self.ext_col[c] + 3], x[self.ext_col[c] + 3:self.ext_col[c] + 6]
        else:
            rvec, t = self.rvec0[c], cam.t
        K, dist = cam.K, cam.dist
        if self.intr_col[c] is not None:
            f, cx, cy, k1, k2 = x[self.intr_col[c]:self.intr_col[c] + N_INTRINSICS]
            aspect = cam.K[1, 1] / cam.K[0, 0]
            K = np.array([[f, cam.K[0, 1], cx], [0.0, f * aspect, cy], [0.0, 0.0, 1.0]])
            dist = np.array([k1, k2, cam.dist[2], cam.dist[3], cam.dist[4]])
        return np.asarray(rvec, float), np.asarray(t, float), K, dist

    def models(self, x: np.ndarray) -> list[CameraModel]:
        import cv2

        out = []
        for c, cam in enumerate(self.cameras):
            rvec, t, K, dist = self.unpack(x, c)
            out.append(replace(cam, K=K.copy(), dist=dist.copy(), R=cv2.Rodrigues(rvec)[0], t=t.copy()))
        return out

    def project(self, x: np.ndarray, c: int, X: np.ndarray, want_camera: bool = True
                ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        """(n, 3) points in camera c -> pixels (n, 2), d/dcamera (n, 2, k_c) or None, d/dpoint (n, 2, 3)."""
        rvec, t, K, dist = self.unpack(x, c)
        uv, dX, J = project_with_jacobian(X, rvec, t, K, dist, want_camera)
        if J is None:
            return uv, None, dX
        blocks = []
        if self.ext_col[c] is not None:
            blocks.append(J[..., 0:6])
        if self.intr_col[c] is not None:
            aspect = K[1, 1] / K[0, 0]
            blocks.append(np.stack([J[..., 6] + aspect * J[..., 7], J[..., 8], J[..., 9], J[..., 10], J[..., 11]],
                                   axis=-1))
        return uv, np.concatenate(blocks, axis=-1) if blocks else np.zeros((len(X), 2, 0)), dX


def _loss_weight(loss: str, z: np.ndarray) -> np.ndarray:
    """z = (r / f_scale)^2 -> rho'(z), the IRLS weight. (Newton's rho' + 2 z rho'' is negative or tiny
    beyond f_scale, where it sends a point with large residuals off; IRLS always descends.)"""
    if loss == "linear":
        return np.ones_like(z)
    if loss == "soft_l1":
        return 1.0 / np.sqrt(1.0 + z)
    if loss == "huber":
        return np.where(z <= 1.0, 1.0, 1.0 / np.sqrt(np.maximum(z, 1.0)))
    if loss == "cauchy":
        return 1.0 / (1.0 + z)
    raise CalibrationError(f"bundle_adjust: loss must be linear, soft_l1, huber or cauchy, got {loss!r}")


def _rho(loss: str, z: np.ndarray) -> np.ndarray:
    """least_squares' loss functions rho(z), z = (r / f_scale)^2."""
    if loss == "linear":
        return z
    if loss == "soft_l1":
        return 2.0 * (np.sqrt(1.0 + z) - 1.0)
    if loss == "huber":
        return np.where(z <= 1.0, z, 2.0 * np.sqrt(np.maximum(z, 1.0)) - 1.0)
    return np.log1p(z)  # cauchy; the name was checked by _loss_weight


class _Reduced:
    """The camera-only problem: each evaluation solves every group's points for the cameras given."""

    def __init__(self, cams: _Cams, obs: np.ndarray, points: np.ndarray, pairs: np.ndarray, dists: np.ndarray,
                 weight: float, loss: str, f_scale: float):
        self.cams, self.pairs, self.dists = cams, pairs, dists
        self.C, self.G, self.M = obs.shape[:3]
        self.seen = np.ascontiguousarray(np.all(np.isfinite(obs), axis=3))                    # (C, G, M)
        self.obs0 = np.ascontiguousarray(np.where(self.seen[..., None], obs, 0.0))
        self.pairs_i = np.ascontiguousarray(pairs, np.int64).reshape(-1, 2)
        self.dists_f = np.ascontiguousarray(dists, float).reshape(-1)
        # each camera's parameter columns in the kernels' order (rvec, t, f, cx, cy, k1, k2); -1: held
        self.cam_cols = np.full((self.C, 11), -1, np.int64)
        for c in range(self.C):
            if cams.ext_col[c] is not None:
                self.cam_cols[c, :6] = cams.ext_col[c] + np.arange(6)
            if cams.intr_col[c] is not None:
                self.cam_cols[c, 6:] = cams.intr_col[c] + np.arange(N_INTRINSICS)
        self.points = points.copy()
        self.weight, self.loss, self.f_scale = weight, loss, f_scale
        self._key: bytes | None = None
        self._S = None
        self._points_at = self.points

    def _linearise(self, x: np.ndarray, X: np.ndarray):
        """X (G, M, 3) points -> r (C, G, M, 2), Jp (C, G, M, 2, 3), Jc [C x (G, M, 2, k_c)] (zero where
        unseen); distance residuals rd (G, K) and their d/dX_a u (G, K, 3)."""
        G, M = X.shape[0], self.M
        seen, obs0 = self.seen, self.obs0
        r = np.empty((self.C, G, M, 2))
        Jp = np.empty((self.C, G, M, 2, 3))
        Jc = []
        flat = X.reshape(-1, 3)
        for c in range(self.C):
            proj, jc, jp = self.cams.project(x, c, flat)
            m = seen[c][..., None]
            r[c] = np.where(m, proj.reshape(G, M, 2) - obs0[c], 0.0)
            Jp[c] = np.where(m[..., None], jp.reshape(G, M, 2, 3), 0.0)
            Jc.append(np.where(m[..., None], jc.reshape(G, M, 2, -1), 0.0))
        d = X[:, self.pairs[:, 0]] - X[:, self.pairs[:, 1]]              # (G, K, 3)
        n = np.linalg.norm(d, axis=2)
        rd = self.weight * (n - self.dists)
        u = self.weight * d / np.where(n > 0, n, 1.0)[..., None]
        return r, Jp, Jc, rd, u

    def _normal(self, r, Jp, rd, u):
        """IRLS normal equations of every group's points for the robust cost -> A (G, 3M, 3M),
        gradient g (G, 3M), and the weights w (C, G, M, 2)."""
        G, M, C = r.shape[1], self.M, self.C
        H = w = _loss_weight(self.loss, (r / self.f_scale) ** 2)
        Hd = wd = _loss_weight(self.loss, (rd / self.f_scale) ** 2)
        # sum over cameras and u/v rows as one batched matmul: (G M, 3, 2C) @ (G M, 2C, 3)
        JH = (Jp * H[..., None]).transpose(1, 2, 4, 0, 3).reshape(G * M, 3, 2 * C)
        Am = np.matmul(JH, Jp.transpose(1, 2, 0, 3, 4).reshape(G * M, 2 * C, 3)).reshape(G, M, 3, 3)
        gm = np.einsum("cgmji,cgmj->gmi", Jp, w * r)
        A = np.zeros((G, M, 3, M, 3))
        for m in range(M):
            A[:, m, :, m, :] = Am[:, m]
        uu = Hd[..., None, None] * u[..., :, None] * u[..., None, :]
        gd = (wd * rd)[..., None] * u
        for k, (a, b) in enumerate(self.pairs):
            A[:, a, :, a, :] += uu[:, k]
            A[:, b, :, b, :] += uu[:, k]
            A[:, a, :, b, :] -= uu[:, k]
            A[:, b, :, a, :] -= uu[:, k]
            gm[:, a] += gd[:, k]
            gm[:, b] -= gd[:, k]
        A = A.reshape(G, 3 * M, 3 * M) + 1e-12 * np.eye(3 * M)
        return A, gm.reshape(G, 3 * M), H

    def solve_points(self, x: np.ndarray, max_iter: int = 10, tol: float = 1e-7) -> float:
        """Points for cameras x by IRLS Gauss-Newton steps from the predicted solution (compiled:
        bundle_kernels.point_steps) -> the robust cost sum f_scale^2 rho(z) at them; self.points set."""
        from .bundle_kernels import LOSS_CODES, point_steps

        X = self.points
        if self._S is not None:      # first-order prediction from the last Jacobian: d points / d cameras
            X = self._X_lin + (self._S @ (x - self._x_lin)).reshape(X.shape)
        X = np.ascontiguousarray(X, float)
        R, _, t, K, dist, _ = self._kernel_cameras(x)
        args = (R, t, K, dist, self.obs0, self.seen, self.pairs_i, self.dists_f, float(self.weight),
                LOSS_CODES[self.loss], float(self.f_scale))
        active = np.arange(self.G)      # groups still moving: a few slow ones must not cost the rest
        for it in range(max_iter):
            step, _ = point_steps(X, active, *args)
            X[active] += step
            active = active[np.max(np.abs(step), axis=(1, 2)) >= tol]
            if not len(active):
                break
        _, costs = point_steps(X, np.arange(self.G), *args)
        log.debug("points solved in %d iterations, %d groups short of %.0e m", it + 1, len(active), tol)
        self.points = X
        return float(costs.sum())

    def _kernel_cameras(self, x: np.ndarray):
        """Cameras at x as the kernels take them: R (C, 3, 3), dR (C, 3, 3, 3), t, K, dist, aspect (C,)."""
        import cv2

        parts = [self.cams.unpack(x, c) for c in range(self.C)]
        RdR = [cv2.Rodrigues(p[0]) for p in parts]
        R = np.stack([a for a, _ in RdR])
        dR = np.stack([d.reshape(3, 3, 3) for _, d in RdR])      # Rodrigues' (3, 9): [k, 3 i + j]
        t, K, dist = (np.ascontiguousarray(np.stack([p[i] for p in parts]), float) for i in (1, 2, 3))
        return R, dR, t, K, dist, K[:, 1, 1] / K[:, 0, 0]

    def _schur_blocks(self, x: np.ndarray):
        from .bundle_kernels import LOSS_CODES, schur_blocks

        R, dR, t, K, dist, aspect = self._kernel_cameras(x)
        return schur_blocks(np.ascontiguousarray(self.points, float), R, dR, t, K, dist, aspect, self.cam_cols,
                            self.cams.n, self.obs0, self.seen, self.pairs_i, self.dists_f, float(self.weight),
                            LOSS_CODES[self.loss], float(self.f_scale))

    def fun(self, x: np.ndarray) -> np.ndarray:
        """-> f (n + 1,) = [0, ..., 0, sqrt(cost2)]: only the cost, from the points solved for x.

        least_squares reads f alone at every trial point, and f with the Jacobian only at the points it
        accepts (its gradient is J' f there); jac() turns the reduced system into a J whose J' f is the
        reduced gradient for exactly this f. A trial step it rejects, and the last evaluation that ends
        the run, so cost no Schur complement."""
        key = x.tobytes()
        if key != self._key:
            cost2 = self.solve_points(x)
            self._f = np.zeros(self.cams.n + 1)
            self._f[-1] = np.sqrt(cost2)
            self._key, self._points_at = key, self.points
        return self._f

    def jac(self, x: np.ndarray) -> np.ndarray:
        """-> J (n + 1, n): the reduced problem at x, compressed to n + 1 rows, for fun(x)'s f.

        With w = rho'(z) (IRLS weights), the reduced camera system M = J_r' W J_r (the Schur complement
        Jc' W Jc - B' A^-1 B, never forming J_r) and gradient b = J_r' W r give [R; 0] with R' R = M and
        z = [R'^-1 b; e], e chosen so that |z|^2 = sum f_scale^2 rho(z), the robust cost. The Householder
        reflection H taking z onto f (|z| = |f|) makes J = H [R; 0]: J' J = M and J' f = R' z_1..n = b.
        least_squares thus sees exactly the cost, its gradient and a Gauss-Newton model, in n + 1 rows
        instead of one per observation. (e is real: b' M^-1 b <= sum w r^2 <= the cost, rho concave.)
        """
        import scipy.linalg as sl

        f = self.fun(x)
        self.points = self._points_at
        Mc, bc, Y, gy, S = self._schur_blocks(x)
        n = self.cams.n
        Y = Y.reshape(-1, n)
        self._S, self._X_lin, self._x_lin = S.reshape(-1, n), self.points.copy(), x.copy()  # d points / d cameras
        Mr = Mc - sl.blas.dsyrk(1.0, Y.T, trans=0, lower=0) if n else Mc       # Y'Y: the upper triangle
        Mr = np.triu(Mr) + np.triu(Mr, 1).T
        b = bc - Y.T @ gy.reshape(-1)
        Mr = 0.5 * (Mr + Mr.T) + 1e-12 * np.trace(Mr) / max(n, 1) * np.eye(n)
        R = sl.cholesky(Mr, lower=False)
        head = sl.solve_triangular(R, b, trans="T", lower=False)
        z = np.r_[head, np.sqrt(max(f[-1] ** 2 - head @ head, 0.0))]
        J = np.vstack([R, np.zeros((1, n))])
        v = z - f
        vv = v @ v
        if vv > 1e-30 * max(f @ f, 1e-300):
            J -= np.outer(v, (2.0 / vv) * (v @ J))
        return J


class _Full:
    """Cameras and points in one sparse problem; the CSR pattern is fixed, only values change."""

    def __init__(self, cams: _Cams, obs: np.ndarray, pairs: np.ndarray, dists: np.ndarray, weight: float):
        C, G, M = obs.shape[:3]
        flat = obs.reshape(C, G * M, 2)
        self.cams, self.weight = cams, weight
        self.idx = [np.flatnonzero(np.all(np.isfinite(flat[c]), axis=1)) for c in range(C)]
        self.obs = [flat[c, self.idx[c]] for c in range(C)]
        self.pairs = (np.arange(G)[:, None, None] * M + pairs[None]).reshape(-1, 2)
        self.dists = np.tile(dists, G)
        self.pt_col = cams.n
        self.n = cams.n + 3 * G * M
        indices, counts = [], []
        for c in range(C):
            cc, n = cams.cols(c), len(self.idx[c])
            per = np.hstack([np.broadcast_to(cc, (n, len(cc))), self.pt_col + 3 * self.idx[c][:, None] + np.arange(3)])
            indices.append(np.repeat(per, 2, axis=0).ravel())
            counts.append(np.full(2 * n, per.shape[1]))
        a, b = self.pairs[:, 0], self.pairs[:, 1]
        indices.append(np.hstack([self.pt_col + 3 * a[:, None] + np.arange(3),
                                  self.pt_col + 3 * b[:, None] + np.arange(3)]).ravel())
        counts.append(np.full(len(a), 6))
        self.indices = np.concatenate(indices).astype(np.int32)
        self.indptr = np.concatenate([[0], np.cumsum(np.concatenate(counts))]).astype(np.int32)
        self.rows = len(self.indptr) - 1

    def pattern(self) -> sp.csr_matrix:
        return sp.csr_matrix((np.ones(len(self.indices)), self.indices, self.indptr), shape=(self.rows, self.n))

    def evaluate(self, x: np.ndarray, want_jac: bool):
        X = x[self.pt_col:].reshape(-1, 3)
        res, data = [], []
        for c in range(len(self.idx)):
            if not len(self.idx[c]):
                continue
            proj, jc, jp = self.cams.project(x, c, X[self.idx[c]], want_jac)
            res.append((proj - self.obs[c]).ravel())
            if want_jac:
                data.append(np.concatenate([jc, jp], axis=2).ravel())
        d = X[self.pairs[:, 0]] - X[self.pairs[:, 1]]
        n = np.linalg.norm(d, axis=1)
        res.append(self.weight * (n - self.dists))
        if not want_jac:
            return np.concatenate(res)
        u = self.weight * d / n[:, None]
        data.append(np.hstack([u, -u]).ravel())
        return sp.csr_matrix((np.concatenate(data), self.indices, self.indptr), shape=(self.rows, self.n))


def _counted(fun, progress: Progress | None, what: str, total: int):
    """fun, reporting each call to progress (what, calls so far, total) when there is one."""
    if progress is None:
        return fun
    calls = [0]

    def counted(x):
        calls[0] += 1
        progress(what, min(calls[0], total), total)
        return fun(x)

    return counted


COARSE_GROUPS = 400  # groups in the first coarse level; each further level holds 8 times as many


def _coarse_levels(G: int, first: int) -> list[np.ndarray]:
    """G groups -> indices of the nested, evenly strided subsets solved before all G (none when G is small).

    The reduced method's cost per evaluation is linear in groups, and most evaluations are spent
    walking from the start to the basin of the minimum: those steps are taken on a subset, so that
    the full problem starts next to its minimum and needs only its last few evaluations. The result
    is the full problem's minimum (all groups), not the subset's."""
    levels, n = [], first
    while first > 0 and 2 * n <= G:
        levels.append(np.unique(np.linspace(0, G - 1, n).round().astype(int)))
        n *= 8
    return levels


def bundle_adjust(cameras: Sequence[CameraModel], obs: np.ndarray, points: np.ndarray,
                  fixed_cameras: Sequence[int] = (0,), refine_intrinsics: bool = False,
                  pairs: np.ndarray | None = None, distances: np.ndarray | None = None,
                  distance_weight: float = 1000.0, loss: str = "soft_l1", f_scale_px: float = 1.0,
                  method: str = "reduced", jac: str = "analytic", max_nfev: int = 100,
                  ftol: float = 1e-6, xtol: float = 1e-10, coarse_groups: int = COARSE_GROUPS,
                  progress: Progress | None = None) -> BundleResult:
    """Refine C cameras and G x M points from (C, G, M, 2) distorted-pixel observations (NaN: not seen).

    (C, P, 2) observations with (P, 3) points are read as M = 1. points: (G, M, 3) start, metres.
    pairs: (K, 2) marker indices within a group whose distance should be distances (K,) metres,
    weighted distance_weight px per metre (1000: 1 mm counts as 1 px). A group takes part only if
    each of its points is seen by two cameras. loss / f_scale_px: robust loss and its scale (px).
    method: 'reduced' or 'full'; jac ('full' only): 'analytic' or '2-point' (finite differences).
    coarse_groups ('reduced' only): the reduced method first solves evenly strided subsets of the
    groups (coarse_groups, then 8 times as many, ..., while under half of them), each from the last
    one's cameras, then all groups (_coarse_levels); 0 solves all groups from the start.
    progress(what, done, total), if given, is called at each evaluation (done of at most max_nfev).
    """
    obs = np.asarray(obs, float)
    points = np.asarray(points, float)
    C = len(cameras)
    if obs.ndim == 3:
        obs, points = obs[:, :, None], points[:, None]
    if obs.ndim != 4 or obs.shape[0] != C or obs.shape[3] != 2:
        raise CalibrationError(f"bundle_adjust: observations must be (C={C}, G, M, 2), got {obs.shape}")
    G, M = obs.shape[1:3]
    if points.shape != (G, M, 3):
        raise CalibrationError(f"bundle_adjust: points must be (G={G}, M={M}, 3), got {points.shape}")
    pairs = np.zeros((0, 2), int) if pairs is None else np.sort(np.asarray(pairs, int).reshape(-1, 2), axis=1)
    dists = np.zeros(0) if distances is None else np.broadcast_to(np.asarray(distances, float), (len(pairs),))
    if len(pairs) and (pairs.min() < 0 or pairs.max() >= M or np.any(pairs[:, 0] == pairs[:, 1])):
        raise CalibrationError(f"bundle_adjust: pairs must name two different markers of 0..{M - 1}, got {pairs.tolist()}")
    fixed = {int(c) for c in fixed_cameras}
    if not fixed or not fixed <= set(range(C)):
        raise CalibrationError(f"bundle_adjust: fixed_cameras {sorted(fixed)} must name at least one of the {C} cameras")
    if len(fixed) < 2 and not len(pairs):
        raise CalibrationError("bundle_adjust: the scale is free: give distance constraints (wand) or fix two cameras")
    if method not in ("reduced", "full") or jac not in ("analytic", "2-point"):
        raise CalibrationError(f"bundle_adjust: method must be 'reduced' or 'full' and jac 'analytic' or '2-point', "
                               f"got {method!r}, {jac!r}")
    _loss_weight(loss, np.zeros(1))
    seen = np.all(np.isfinite(obs), axis=3)
    use = np.all(seen.sum(axis=0) >= 2, axis=1) & np.all(np.isfinite(points), axis=(1, 2))   # (G,)
    if not use.any():
        raise CalibrationError("bundle_adjust: no group has every point seen by two cameras; nothing to adjust")
    cams = _Cams(cameras, fixed, refine_intrinsics)
    o, p = obs[:, use], points[use]
    kw = dict(method="trf", x_scale="jac", loss=loss, f_scale=f_scale_px, max_nfev=max_nfev,
              ftol=ftol, xtol=xtol, gtol=1e-12)
    if method == "reduced":
        # the robust loss is inside the compressed residuals (see _Reduced._compressed)
        kw_r = {**kw, "loss": "linear"}
        x_cam, nfev_coarse = cams.pack(), 0
        seen_o = np.all(np.isfinite(o), axis=3)
        for sub in _coarse_levels(len(p), coarse_groups):
            if seen_o[:, sub].sum(axis=(1, 2)).min() < 50:     # a camera barely in the subset: no coarse start
                break
            coarse = _Reduced(cams, o[:, sub], p[sub], pairs, dists, distance_weight, loss, f_scale_px)
            sol = least_squares(_counted(coarse.fun, progress, f"bundle adjustment of {len(sub)} frames first",
                                         max_nfev), x_cam, jac=coarse.jac, tr_solver="exact", **kw_r)
            x_cam, nfev_coarse = sol.x, nfev_coarse + sol.nfev
            log.debug("bundle_adjust: %d of %d groups first: %d evaluations", len(sub), len(p), sol.nfev)
        prob = _Reduced(cams, o, p, pairs, dists, distance_weight, loss, f_scale_px)
        sol = least_squares(_counted(prob.fun, progress, f"bundle adjustment of {len(p)} frames", max_nfev),
                            x_cam, jac=prob.jac, tr_solver="exact", **kw_r)
        prob.fun(sol.x)
        x_cam, solved = sol.x, prob._points_at
    else:
        full = _Full(cams, o, pairs, dists, distance_weight)
        x0 = np.r_[cams.pack(), p.ravel()]
        if jac == "analytic":
            sol = least_squares(lambda x: full.evaluate(x, False), x0, jac=lambda x: full.evaluate(x, True),
                                tr_solver="lsmr", **kw)
        else:
            sol = least_squares(lambda x: full.evaluate(x, False), x0, jac="2-point", jac_sparsity=full.pattern(),
                                tr_solver="lsmr", **kw)
        x_cam, solved = sol.x[:cams.n], sol.x[cams.n:].reshape(p.shape)
    new = cams.models(x_cam)
    out = np.full((G, M, 3), np.nan)
    out[use] = solved
    residuals = np.full((C, G, M), np.nan)
    for c, cam in enumerate(new):
        m = seen[c] & use[:, None]
        residuals[c][m] = np.linalg.norm(cam.project(out[m]) - obs[c][m], axis=1)
    per_cam = np.array([np.sqrt(np.nanmean(residuals[c] ** 2)) if np.isfinite(residuals[c]).any() else np.nan
                        for c in range(C)])
    r = residuals[np.isfinite(residuals)]
    rms = float(np.sqrt(np.mean(r * r)))
    log.info("bundle_adjust (%s): %d cameras, %d groups of %d points, %d observations: rms %.4f px after %d "
             "evaluations (%s)%s", method, C, int(use.sum()), M, r.size, rms, sol.nfev, sol.message,
             f", {nfev_coarse} on subsets before" if method == "reduced" and nfev_coarse else "")
    return BundleResult(new, out, residuals, rms, per_cam, int(sol.nfev), int(sol.njev or 0), float(sol.cost),
                        str(sol.message))
