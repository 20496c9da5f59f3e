"""The studio wand sweep: the whole volume floor to overhead, pauses that freeze it, the operator's body
hiding the wand, and observe()'s visibility checked against the scene's own occlusion test."""

import functools

import numpy as np
import pytest

from hw_mocks.scene import LFrame, SceneError, ring_layout
from hw_mocks.scene.occlusion import occluded
from hw_mocks.scene.sweep import WandSweep, coverage_per_camera, observe

RATE_HZ = 240.0
SECONDS = 125.0                      # a two-minute wave at the rig's rate: 30,000 frames


@functools.lru_cache(maxsize=1)
def take(n: int = 6000):
    """16 cameras, n frames spread over the take -> (sweep, cameras, times, true points, pixels)."""
    sweep, cams = WandSweep(seed=2), ring_layout(16)
    t = np.linspace(0, SECONDS, n)
    X, obs = observe(sweep, cams, t, sigma_px=0.0)
    return sweep, cams, t, X, obs


def test_sweep_fills_the_volume_floor_to_overhead():
    sweep, cams, t, X, obs = take()
    body = sweep.operator_at(t)
    assert np.all(np.abs(body) <= sweep.area_half + 1e-9)
    assert np.all(body.min(axis=0) < -0.9 * sweep.area_half) and np.all(body.max(axis=0) > 0.9 * sweep.area_half)
    z = X[..., 2]
    assert z.min() >= 0.03 - 1e-9                   # the wand never goes through the floor
    assert np.quantile(z, 0.02) < 0.3 and np.quantile(z, 0.98) > 2.2       # knee height to overhead, often
    # every camera of the 16 sees the wand across most of its image (the old wand stayed in 15-27 %)
    cover = coverage_per_camera(obs, cams)
    assert cover.min() >= 0.8, cover
    assert np.all(np.isfinite(obs).all(axis=(2, 3)).sum(axis=1) > 0.6 * len(t))


def test_pauses_freeze_the_wand_and_the_operator():
    sweep = WandSweep(seed=2)
    assert len(sweep.pauses) >= 5
    (t0, length), = sweep.pauses[:1]
    inside = t0 + np.linspace(0.01, length - 0.01, 5)
    P = sweep.positions_at(inside)
    assert np.abs(P - P[0]).max() < 1e-12
    assert np.abs(sweep.operator_at(inside) - sweep.operator_at(inside[:1])).max() < 1e-12
    before = sweep.positions_at(np.array([t0 - 0.5, t0 - 0.25]))
    assert np.linalg.norm(before[1] - before[0], axis=1).max() > 0.01       # it moves outside the pauses
    assert sweep.sweep_time(np.array([t0 + length + 1.0]))[0] == pytest.approx(t0 + 1.0)


def test_operator_hides_the_wand_as_the_scene_occlusion_test_says():
    sweep, cams, t, X, obs = take()
    bare = observe(type("Bare", (), {"positions_at": sweep.positions_at})(), cams, t)[1]   # no body
    hidden = np.isfinite(bare[..., 0]) & ~np.isfinite(obs[..., 0])
    frac = hidden.sum() / np.isfinite(bare[..., 0]).sum()
    assert 0.02 < frac < 0.2, frac
    eye = np.stack([c.center for c in cams])
    for f in np.linspace(0, len(t) - 1, 40).astype(int):         # per frame, the scene's own test
        a, b, r = sweep.capsules_at(t[f])
        ref = occluded(eye, X[f], a, b, r) & np.isfinite(bare[:, f, :, 0])
        assert np.array_equal(ref, hidden[:, f]), f
    # the L-frame on the floor is hidden by the operator standing between it and a camera
    lf = observe(LFrame(), cams, t, occluder=sweep)[1]
    assert 0 < (~np.isfinite(lf[..., 0])).sum()


def test_observe_noise_and_dropout():
    sweep, cams = WandSweep(seed=1), ring_layout(4)
    t = np.linspace(0, 20, 400)
    _, exact = observe(sweep, cams, t)
    _, noisy = observe(sweep, cams, t, sigma_px=0.1, seed=3, dropout=0.1)
    both = np.isfinite(noisy[..., 0])
    assert not np.any(both & ~np.isfinite(exact[..., 0]))
    assert 0.85 < both.sum() / np.isfinite(exact[..., 0]).sum() < 0.95
    assert np.std(noisy[both] - exact[both]) == pytest.approx(0.1, rel=0.05)


def test_sweep_refuses_a_nonsense_volume():
    with pytest.raises(SceneError, match="z_range"):
        WandSweep(z_range=(2.0, 1.0))


def test_sim_rig_films_the_sweep():
    from hw_mocks.rig import scene_from_name
    from hw_mocks.scene_render import view_truth

    scene = scene_from_name("sweep", seed=2)
    assert scene.labels[:3] == ["WAND1", "WAND2", "WAND3"] and "LFRAME_O" in scene.labels
    cams = ring_layout(16)
    sweep = scene.part("wand")
    # the renderer hides what the operator hides: its truth agrees with observe() on the wand
    for t in (3.0, 41.5, 97.25):
        _, obs = observe(sweep, cams, np.array([t]))
        for c, cam in enumerate(cams):
            truth, _ = view_truth(cam, scene, t, t, blur=False)
            assert np.array_equal(truth.visible[:3], np.isfinite(obs[c, 0, :, 0])), (t, cam.name)
