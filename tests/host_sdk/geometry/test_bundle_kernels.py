"""The compiled point step against the numpy normal equations it replaces in the inner loop: the same
IRLS Gauss-Newton step and robust cost for every loss, on observations with unseen markers."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from host_sdk.geometry.bundle import _Cams, _Reduced, _rho
from host_sdk.geometry.bundle_kernels import LOSS_CODES, point_steps
from hw_mocks.scene.layout import ring_layout
from test_bundle import perturbed
from test_wand import WAND, wand_observations


@pytest.mark.parametrize("loss", sorted(LOSS_CODES))
def test_point_step_and_cost_match_the_numpy_normal_equations(loss):
    truth = ring_layout(4)
    X, obs = wand_observations(truth, 60, 0.3, seed=2)
    cams = _Cams(perturbed(truth, 3), {0}, False)
    pairs, dists = WAND.pairs()
    X0 = X + np.random.default_rng(1).normal(0, 0.003, X.shape)      # points a few mm off
    prob = _Reduced(cams, obs, X0, np.sort(pairs, axis=1), dists, 1000.0, loss, 1.0)
    x = cams.pack()
    r, Jp, _, rd, u = prob._linearise(x, X0)
    A, g, _ = prob._normal(r, Jp, rd, u)
    ref = -np.linalg.solve(A, g[..., None])[..., 0].reshape(X.shape)
    cost_ref = np.sum(_rho(loss, r ** 2), axis=(0, 2, 3)) + np.sum(_rho(loss, rd ** 2), axis=1)   # f_scale 1
    parts = [cams.unpack(x, c) for c in range(4)]
    R = np.stack([cv2.Rodrigues(p[0])[0] for p in parts])
    t, K, dist = (np.stack([p[i] for p in parts]) for i in (1, 2, 3))
    groups = np.arange(len(X))
    steps, costs = point_steps(np.ascontiguousarray(X0), groups, R, t, K, dist, prob.obs0, prob.seen,
                               prob.pairs_i, prob.dists_f, 1000.0, LOSS_CODES[loss], 1.0)
    assert (~prob.seen).any()                                        # unseen markers are in the test
    assert np.allclose(steps, ref, rtol=1e-7, atol=1e-12)
    assert np.allclose(costs, cost_ref, rtol=1e-10)
    assert np.abs(ref).max() > 1e-3                                  # a real step, not a converged point


@pytest.mark.parametrize("refine", [False, True])
def test_schur_blocks_match_the_numpy_schur_complement(refine):
    """The reduced camera system (Schur complement, reduced gradient, d points / d cameras) from the
    compiled pass against the same built from the numpy Jacobians, extrinsics alone and with intrinsics."""
    truth = ring_layout(4)
    X, obs = wand_observations(truth, 50, 0.3, seed=4)
    cams = _Cams(perturbed(truth, 5), {0}, refine)
    pairs, dists = WAND.pairs()
    prob = _Reduced(cams, obs, X + 0.002, np.sort(pairs, axis=1), dists, 1000.0, "soft_l1", 1.0)
    x = cams.pack() * (1 + 1e-4)
    r, Jp, Jc, rd, u = prob._linearise(x, prob.points)
    A, gp, w = prob._normal(r, Jp, rd, u)
    G, M, n = prob.G, prob.M, cams.n
    B = np.zeros((G, M, 3, n))
    Mc = np.zeros((n, n))
    bc = np.zeros(n)
    for c in range(4):
        cols = cams.cols(c)
        if not len(cols):
            continue
        B[..., cols] += np.matmul((Jp[c] * w[c][..., None]).swapaxes(2, 3), Jc[c])
        jc, ww = Jc[c].reshape(-1, len(cols)), w[c].reshape(-1)
        Mc[np.ix_(cols, cols)] += (jc * ww[:, None]).T @ jc
        bc[cols] += jc.T @ (ww * r[c].reshape(-1))
    B = B.reshape(G, 3 * M, n)
    AiB = np.linalg.solve(A, B)
    ref_M = Mc - np.einsum("gia,gib->ab", B, AiB)
    ref_b = bc - np.einsum("gia,gi->a", AiB, gp)
    Mk, bk, Y, gy, S = prob._schur_blocks(x)
    Yf = Y.reshape(-1, n)
    assert np.allclose(Mk - Yf.T @ Yf, ref_M, rtol=1e-8, atol=1e-8 * np.abs(ref_M).max())
    assert np.allclose(bk - Yf.T @ gy.reshape(-1), ref_b, rtol=1e-8, atol=1e-8 * np.abs(ref_b).max())
    assert np.allclose(S, -AiB, rtol=1e-8, atol=1e-10)
    assert n == 3 * (6 + 5 * refine) + 5 * refine                    # camera 0 held, its intrinsics refined
