"""Detection and 2D tracking on the rendered walk (hw_mocks.scene: procedural walk, ~40 markers,
camera ring, body occlusion, stray reflections), against the renderer's truth."""

import numpy as np
import pytest
from scipy.sparse.csgraph import connected_components

from host_sdk.vision import MERGED, CameraDetector, detect_blobs
from hw_mocks.scene import Scene, ring_layout
from hw_mocks.scene_render import render_take, render_view

RATE = 120.0


@pytest.fixture(scope="module")
def scene():
    return Scene.default(lframe=False)


@pytest.fixture(scope="module")
def cams():
    return ring_layout(4)


def expected_spots(truth):
    """(E, 2) px: the visible markers and the stray reflections (round spots too); (E,) the
    distance from each to the nearest other one; (E,) how far from each its blob's centroid may lie.

    Spots closer than ~3 σ (8 px) are one blob, its centroid between them: within 0.6 of the gap
    of a pair, and anywhere up to the farthest member of a chain of three or more (a hand swinging
    past two pelvis markers in one view)."""
    xy = np.vstack([truth.xy[truth.visible], truth.strays_xy])
    d = np.linalg.norm(xy[:, None] - xy[None], axis=2)
    np.fill_diagonal(d, np.inf)
    sep = d.min(axis=1)
    _, group = connected_components(d < 8, directed=False)
    reach = np.where(sep < 8, 0.6 * sep + 0.3, 0.3)
    for g in np.unique(group):
        members = np.flatnonzero(group == g)
        if len(members) >= 3:
            reach[members] = d[np.ix_(members, members)].max(axis=1, initial=0, where=np.isfinite(d[np.ix_(members, members)])) + 0.3
    return xy, sep, reach


def test_walk_frames_no_missed_and_no_false_markers(scene, cams):
    errs, n_checked = [], 0
    for cam in cams:
        for t in np.linspace(0.2, 8.0, 6):
            img, truth = render_view(cam, scene, t, t + 500e-6)
            det = detect_blobs(img)
            exp, sep, reach = expected_spots(truth)
            d = np.linalg.norm(det.xy[:, None] - exp[None], axis=2)  # (N, E)
            assert np.all((d <= reach[None]).any(axis=0)), f"{cam.name} t={t}: missed {exp[~(d <= reach).any(0)]}"
            assert np.all((d <= reach[None]).any(axis=1)), f"{cam.name} t={t}: false {det.xy[~(d <= reach).any(1)]}"
            lone = (sep[d.argmin(axis=1)] > 8) & ((det.flags & MERGED) == 0)
            errs.append(d.min(axis=1)[lone])
            n_checked += len(exp)
    e = np.concatenate(errs)
    assert n_checked > 500
    assert np.sqrt(np.mean(e ** 2)) < 0.05  # lone unsaturated markers and strays, lens distortion included


def test_walk_tracking_keeps_identities(scene, cams):
    """2 s of the walk at 120 Hz on four cameras through CameraDetector (windows between full frames)."""
    frames = 240
    times = np.arange(frames) / RATE
    dets = [CameraDetector(c.name) for c in cams]
    M = scene.n_markers
    ids = np.full((len(cams), frames, M), -1)
    vis = np.zeros((len(cams), frames, M), bool)
    near = np.full((len(cams), frames, M), np.inf)
    windows = 0
    for k, (_, images, truths) in enumerate(render_take(scene, cams, times)):
        for c, (det, img, truth) in enumerate(zip(dets, images, truths)):
            det(img)
            windows += det.mode == "windows"
            tr = det.tracks
            xy = np.where(truth.visible[:, None], truth.xy, np.nan)
            vis[c, k] = truth.visible
            others = np.vstack([xy, truth.strays_xy])
            dd = np.linalg.norm(xy[:, None] - others[None], axis=2)
            dd[np.arange(M), np.arange(M)] = np.nan
            near[c, k] = np.nanmin(np.where(np.isnan(dd), np.inf, dd), axis=1)
            d = np.linalg.norm(tr.xy[:, None] - xy[None], axis=2)
            d = np.where(np.isnan(d), np.inf, d)
            hit = tr.observed & (d.min(axis=1) < 0.5)
            ids[c, k, d.argmin(axis=1)[hit]] = tr.ids[hit]
    assert windows > 0.8 * frames * len(cams)  # most frames searched only around the tracks
    # Markers that stay visible and never come within the search range of another spot.
    search = dets[0].tracker.params.search_px
    steady = vis.all(axis=1) & (near.min(axis=1) > search)  # (C, M)
    assert steady.sum() >= 15
    for c in range(len(cams)):
        for m in np.flatnonzero(steady[c]):
            got = ids[c, :, m]
            assert (got >= 0).mean() > 0.99, (cams[c].name, scene.labels[m])
            assert len(set(got[got >= 0])) == 1, (cams[c].name, scene.labels[m], set(got))
            # ... and no track that ever followed it follows anything else.
            tid = got[got >= 0][0]
            assert set(np.flatnonzero((ids[c] == tid).any(axis=0))) == {m}
