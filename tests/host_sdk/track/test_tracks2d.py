"""Tracker2D on synthetic smooth trajectories with exact truth: identities, occlusion bridging, death, birth."""

import numpy as np
import pytest

from host_sdk.track import KalmanModel, TrackError, TrackParams, Tracker2D


def lissajous(rng, n=40, frames=600, dt=1 / 120):
    """(n, frames, 2) px smooth paths: up to ~750 px/s and ~6000 px/s², like limbs at 120 Hz."""
    t = np.arange(frames) * dt
    ph = rng.uniform(0, 2 * np.pi, (n, 1))
    A = rng.uniform(20, 100, (n, 1))
    f = rng.uniform(0.3, 1.0, (n, 1))
    c = rng.uniform(150, (1130, 650), (n, 2))
    return np.stack([c[:, :1] + A * np.cos(2 * np.pi * f * t + ph),
                     c[:, 1:] + A * np.sin(2 * np.pi * 1.3 * f * t + ph)], axis=-1)


def run(tracker, truth, rng, drop=None, noise=0.05):
    """Feeds shuffled noisy detections; returns ids (n, frames) per true marker (-1: not observed) and frames."""
    n, F, _ = truth.shape
    ids = np.full((n, F), -1)
    frames = []
    for k in range(F):
        keep = np.ones(n, bool) if drop is None else ~drop[:, k]
        order = rng.permutation(np.flatnonzero(keep))
        fr = tracker.step(truth[order, k] + rng.normal(0, noise, (len(order), 2)))
        obs = fr.observed
        ids[order[fr.detection[obs]], k] = fr.ids[obs]
        frames.append(fr)
    return ids, frames


def test_no_identity_switches_on_smooth_paths():
    rng = np.random.default_rng(0)
    truth = lissajous(rng)
    ids, frames = run(Tracker2D(), truth, rng)
    assert all(len(set(r)) == 1 for r in ids)  # one id per marker for the whole clip
    assert len(set(ids[:, 0])) == truth.shape[0]
    err = []
    for k, fr in enumerate(frames):
        marker = {tid: n for n, tid in enumerate(ids[:, k])}
        err.append(fr.xy - truth[[marker[i] for i in fr.ids], k])
    err = np.linalg.norm(np.concatenate(err), axis=1)
    assert np.sqrt(np.mean(err ** 2)) < 0.1  # filtered positions closer than the 0.07 px noise would allow alone


@pytest.mark.parametrize("gap", [1, 4, 8])
def test_occlusion_is_bridged_by_the_prediction(gap):
    rng = np.random.default_rng(1)
    truth = lissajous(rng, n=10, frames=120)
    # The hidden marker turns gently (≈ 200 px/s²): its constant-velocity prediction stays
    # within the search range over the longest gap, so it can be picked up again.
    t = np.arange(120) / 120
    truth[3] = np.stack([500 + 30 * np.cos(2 * np.pi * 0.4 * t), 300 + 30 * np.sin(2 * np.pi * 0.4 * t)], axis=1)
    p = TrackParams(max_missed=8)
    drop = np.zeros(truth.shape[:2], bool)
    drop[3, 60:60 + gap] = True
    tr = Tracker2D(p)
    ids_a, _ = run(tr, truth[:, :60], rng)
    tid = ids_a[3, 59]
    state = tr.X[tr.ids == tid][0].copy()  # filtered [x, y, vx, vy] after the last sighting
    ids_b, frames = run(tr, truth[:, 60:], rng, drop[:, 60:])
    assert set(ids_a[3]) == {tid} and set(ids_b[3][ids_b[3] >= 0]) == {tid}  # one id across the gap
    for j in range(gap):
        fr = frames[j]
        k = np.flatnonzero(fr.ids == tid)[0]
        assert not fr.observed[k] and fr.missed[k] == j + 1
        # The value during the gap is the model's prediction F^(j+1) X from the last filtered state.
        np.testing.assert_allclose(fr.xy[k], state[:2] + state[2:] * p.model.dt * (j + 1), atol=1e-9)
    back = frames[gap]
    assert back.observed[back.ids == tid][0]
    assert np.linalg.norm(back.xy[back.ids == tid][0] - truth[3, 60 + gap]) < 0.3


def test_track_dies_after_max_missed_and_a_new_one_is_born():
    rng = np.random.default_rng(2)
    truth = lissajous(rng, n=10, frames=80)
    p = TrackParams(max_missed=3)
    drop = np.zeros(truth.shape[:2], bool)
    drop[5, 30:34] = True  # one frame more than max_missed
    ids, frames = run(Tracker2D(p), truth, rng, drop)
    old, new = ids[5, 29], ids[5, 34]
    assert old != new and new >= 0
    assert old in frames[33].died and old not in frames[32].died
    assert new in frames[34].born
    assert all(len(set(r)) == 1 for i, r in enumerate(ids) if i != 5)


def test_two_markers_crossing_keep_their_ids():
    t = np.arange(100) / 120
    a = np.stack([400 + 600 * t, 300 + 0 * t], axis=1)  # 5 px/frame, crossing at frame 50
    b = np.stack([400 + 600 * t, 300 + 400 * (t - t[50])], axis=1)
    truth = np.stack([a, b])
    ids, _ = run(Tracker2D(), truth, np.random.default_rng(3), noise=0.03)
    close = np.linalg.norm(a - b, axis=1) < 1.0
    far = ~close
    assert len(set(ids[0][far])) == 1 and len(set(ids[1][far])) == 1 and ids[0, 0] != ids[1, 0]


def test_bad_input_gets_a_clear_error():
    tr = Tracker2D()
    with pytest.raises(TrackError, match=r"\(N, 2\)"):
        tr.step(np.zeros((3, 3)))
    with pytest.raises(TrackError, match="dt"):
        tr.step(np.zeros((3, 2)), dt=-1)
    with pytest.raises(TrackError, match="max_missed"):
        TrackParams(max_missed=2.5)
    with pytest.raises(TrackError):
        TrackParams(model=KalmanModel(), search_px=0)
