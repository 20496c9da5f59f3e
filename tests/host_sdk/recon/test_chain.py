"""The whole chain on the simulated rig, against the scene's truth (issue 11's Must show).

Rendered frames -> tracked detection -> wand calibration + ground plane (``world``) ->
correspondence, triangulation, 3D tracks, labels (``Reconstructor``) -> gap filling. The floor is
the error of triangulating the same detected centroids with the true cameras and the true
correspondences (each camera's detection nearest to a marker's true image, both ways, within
1 px), every such view kept.
"""

from __future__ import annotations

import numpy as np
import pytest

from recon_data import WALK_RATE, render_walk
from host_sdk.markers import Markers3D
from host_sdk.recon import CameraPack, Reconstructor, fill_gaps, load_markerset, triangulate_many
from host_sdk.recon.offline import assemble

GHOST_M = 0.01  # a point further than this from every true marker is a ghost


def true_correspondences(cams, dets, truths) -> np.ndarray:
    """-> (F, C, M, 2) px: each marker's detection in each camera, by the renderer's truth."""
    names = [c.name for c in cams]
    M = len(truths[0][0].xyz)
    out = np.full((len(dets), len(cams), M, 2), np.nan)
    for f, (d, tr) in enumerate(zip(dets, truths)):
        for c, n in enumerate(names):
            xy = np.asarray(d[n].xy, float).reshape(-1, 2)
            t = tr[c]
            if not len(xy):
                continue
            dd = np.linalg.norm(t.xy[:, None] - xy[None], axis=2)
            j = np.nanargmin(np.where(np.isfinite(dd), dd, np.inf), axis=1)
            mutual = np.argmin(np.where(np.isfinite(dd), dd, np.inf), axis=0)[j] == np.arange(M)
            good = t.visible & ~t.occluded & (dd[np.arange(M), j] < 1.0) & mutual
            out[f, c, good] = xy[j[good]]
    return out


def run(cams, walk_data):
    _, _, times, dets, _ = walk_data
    recon = Reconstructor(cams, "plug-in-gait-39", rate_hz=WALK_RATE)
    return recon, [recon.step(detections=d, seq=f, t_s=float(times[f])) for f, d in enumerate(dets)]


def errors_vs_truth(results, truths):
    """-> (distance of each point to its nearest true marker (N,) m, nearest marker (N,), label (N,))."""
    d_all, near_all, lab_all = [], [], []
    for r, tr in zip(results, truths):
        X = tr[0].xyz
        d = np.linalg.norm(r.points[:, None] - X[None], axis=2)
        d_all.append(d.min(axis=1, initial=np.inf))
        near_all.append(d.argmin(axis=1) if len(r.points) else np.zeros(0, int))
        lab_all.append(r.label)
    return np.concatenate(d_all), np.concatenate(near_all), np.concatenate(lab_all)


@pytest.fixture(scope="module")
def chain(world, walk):
    true_cams, solved = world
    recon, results = run(solved, walk)
    return true_cams, solved, recon, results


def test_whole_chain_accuracy_is_within_1_1x_the_floor_and_ghosts_are_rare(chain, walk):
    true_cams, _, recon, results = chain
    _, _, _, dets, truths = walk
    obs = true_correspondences(true_cams, dets, truths)
    X = np.stack([tr[0].xyz for tr in truths])
    F, C, M, _ = obs.shape
    tri = triangulate_many(obs.transpose(1, 0, 2, 3).reshape(C, F * M, 2), CameraPack.from_cameras(true_cams),
                           max_px=0.0, warn=False)
    e_floor = np.linalg.norm(tri.points - X.reshape(-1, 3), axis=1)
    e_floor = e_floor[np.isfinite(e_floor)]
    floor = float(np.sqrt(np.mean(e_floor ** 2)))
    d, _, _ = errors_vs_truth(results, truths)
    ghosts = d > GHOST_M
    ours = float(np.sqrt(np.mean(d[~ghosts] ** 2)))
    print(f"\nwhole chain 3D RMS {1e3 * ours:.4f} mm over {int((~ghosts).sum())} points; floor (true cameras, true "
          f"correspondences) {1e3 * floor:.4f} mm over {len(e_floor)}; ratio {ours / floor:.3f}; "
          f"ghosts {int(ghosts.sum())} of {len(d)}")
    assert len(e_floor) > 0.95 * F * M          # nearly every marker is seen by two cameras or more
    assert (~ghosts).sum() >= 0.98 * len(e_floor)  # and the chain finds as many
    assert ours <= 1.1 * floor
    assert ghosts.sum() < 1e-3 * len(d)


def test_labels_are_right_on_999_per_mille_of_marker_frames(chain, walk):
    _, _, recon, results = chain
    _, scene, _, _, truths = walk
    assert list(recon.labels) == scene.labels  # the shipped set is the scene's, in its order
    d, near, lab = errors_vs_truth(results, truths)
    labelled = lab >= 0
    right = labelled & (lab == near) & (d < GHOST_M)
    seen = sum(int((np.stack([t.visible & ~t.occluded for t in tr]).sum(axis=0) >= 2).sum()) for tr in truths)
    print(f"\nlabels right on {int(right.sum())} of {int(labelled.sum())} labelled marker-frames; "
          f"{int(labelled.sum())} labelled of {seen} marker-frames seen by two cameras or more")
    assert right.sum() >= 0.999 * labelled.sum()
    assert labelled.sum() >= 0.97 * seen


def test_gaps_up_to_10_frames_fill_within_2_mm(chain, walk):
    """Gaps cut into each reconstructed trajectory in turn (three random places, 1 to 10 frames,
    while the other markers are seen, as when one marker is hidden) and filled again: rigid
    clusters from their mates, the rest by spline; every filled sample against the truth."""
    _, _, recon, results = chain
    _, _, _, _, truths = walk
    m = assemble(results, recon.labels, WALK_RATE)
    ms = load_markerset()
    M = len(recon.labels)
    X = np.stack([tr[0].xyz for tr in truths])[:, :M]
    rng = np.random.default_rng(3)
    errors, n_rigid, n_spline = [], 0, 0
    for k in range(M):
        holes = np.zeros(m.xyz.shape[:2], bool)
        for lo in (10, 45, 80):
            a, n = int(rng.integers(lo, lo + 20)), int(rng.integers(1, 11))
            if m.visible()[a - 8:a + n + 8, k].all():
                holes[a:a + n, k] = True
        cut = m.xyz.copy()
        cut[holes] = np.nan
        filled, rep = fill_gaps(Markers3D(m.labels, cut, m.rate_hz, m.first_frame), ms)
        assert filled.filled[holes].all() and not filled.filled[~holes & m.visible()].any()
        assert np.all(filled.cameras[holes] == 0) and np.isnan(filled.residual[holes]).all()
        errors.append(np.linalg.norm(filled.xyz[holes] - X[holes], axis=1))
        n_rigid += rep.rigid
        n_spline += rep.spline
    err = np.concatenate(errors)
    print(f"\n{n_rigid + n_spline} gaps filled ({n_rigid} rigid, {n_spline} spline), {len(err)} samples: "
          f"error vs truth max {1e3 * err.max():.3f} mm, RMS {1e3 * np.sqrt(np.mean(err ** 2)):.3f} mm")
    assert len(err) > 300 and n_rigid >= 20
    assert err.max() <= 0.002


@pytest.mark.long
def test_long_walk_labels_and_ghosts(world):
    """Four seconds of the walk (a lap and more): labels kept through every occlusion and swap chance."""
    _, solved = world
    data = render_walk(960, seed=1)
    recon, results = run(solved, data)
    d, near, lab = errors_vs_truth(results, data[4])
    labelled = lab >= 0
    assert (labelled & (lab == near) & (d < GHOST_M)).sum() >= 0.999 * labelled.sum()
    assert (d > GHOST_M).sum() < 1e-3 * len(d)
