"""The tracked detector's policy (host_sdk.vision.detector): the rolling band, the full pass on a
fresh loss, and a 10 Hz wand take against full-frame detection on every frame."""

import numpy as np
import pytest

from host_sdk.track import KalmanModel, TrackParams
from host_sdk.vision import BlobParams, CameraDetector, VisionError, detect_blobs, estimate_background, find_candidates
from host_sdk.vision.detector import windows_and_band
from host_sdk.vision.window_kernel import band_kernel
from host_sdk.vision.windows import measure_blobs
from hw_mocks.render import SpotRenderer
from hw_mocks.scene import Scene, ring_layout
from hw_mocks.scene_render import render_take

from hw_mocks.spots import spread_points
from test_windows import walk  # markers on smooth curves at 120 Hz

R = SpotRenderer()


def test_band_candidates_are_the_full_scans_within_the_band():
    rng = np.random.default_rng(20)
    pts = spread_points(rng, 60)
    img = R.render(pts, np.full(len(pts), 2500.0), 1.5, rng)
    p = BlobParams()
    thr = p.threshold(*estimate_background(img))
    full = find_candidates(img, thr, p)
    y0, y1 = 201, 402
    band = find_candidates(img, thr, p, (y0, y1))
    # Blobs wholly inside the band (spots reach ~5 px from their centre) give the same candidates.
    inside = lambda c: c[(c[:, 1] > y0 + 8) & (c[:, 1] < y1 - 8)]  # noqa: E731
    np.testing.assert_array_equal(inside(band), inside(full))
    assert np.all((band[:, 1] >= y0) & (band[:, 1] < y1))
    with pytest.raises(VisionError, match="multiple of row_step"):
        find_candidates(img, thr, p, (200, 400))


def test_windowed_search_is_the_windows_and_the_bands_candidates_outside_them():
    """windows_and_band (one compiled call) against its definition: measure_blobs on the predictions
    and the band's candidates that lie outside every prediction's window."""
    rng = np.random.default_rng(23)
    pts = spread_points(rng, 60, gap=12)
    img = R.render(pts, rng.uniform(1500, 30000, len(pts)), rng.uniform(1.0, 3.5, len(pts)), rng)
    p = BlobParams()
    bg, noise = estimate_background(img)
    thr = p.threshold(bg, noise)
    pred = np.vstack([pts[::2] + rng.normal(0, 1.0, pts[::2].shape), [[np.nan, 3.0], [-9.0, 5.0]]])
    n_cut = 0
    for rows in ((0, 201), (201, 402), (603, 800)):
        got = windows_and_band(img, pred, bg, noise, p, rows)
        cand = find_candidates(img, thr, p, rows)
        far = ~(np.abs(cand[:, None, :] - pred[None, :, :]) <= p.window_px // 2).all(axis=2).any(axis=1)
        want = measure_blobs(img, np.vstack([pred, cand[far]]), p, bg, thr, keep_rejected=False)
        for a, b in zip(got, want):
            np.testing.assert_array_equal(a, b)
        assert len(got.xy) > len(pts) // 2 and far.any()
        simple = band_kernel(img, pred, *rows, p.window_px, bg, thr, p.full_scale, p.min_area, p.max_area, p.row_step,
                             p.min_roundness, p.saturated_min_roundness, p.merge_check_roundness,
                             np.array(p.merge_levels), False)[1]
        n_cut += not simple
    assert n_cut  # big spots cut by their first window: the wider retry ran too
    with pytest.raises(VisionError, match="multiple of row_step"):
        windows_and_band(img, pred, bg, noise, p, (200, 400))


def test_bands_cover_the_frame_in_band_frames_windowed_frames():
    rng = np.random.default_rng(21)
    xy = spread_points(rng, 5)
    img = R.render(xy, np.full(5, 2500.0), 1.5, rng)
    for n in (1, 3, 4, 8):
        det = CameraDetector("c", band_frames=n)
        det(img)
        rows = np.zeros(img.shape[0], int)
        for _ in range(n):
            det(img)
            assert det.mode == "windows"
            rows[det.band[0]:det.band[1]] += 1
        assert (rows == 1).all(), n  # each row once: the bands tile the frame
    with pytest.raises(VisionError, match="band_frames"):
        CameraDetector("c", band_frames=0)


def test_fresh_loss_gets_a_full_pass_and_a_returning_marker_is_found_by_the_band():
    rng = np.random.default_rng(14)
    path = walk(rng, n=4, frames=30)
    det = CameraDetector("c", track=TrackParams(max_missed=2), full_every=10, band_frames=4)
    modes, found0 = [], []
    for k, xy in enumerate(path):
        shown = xy if not 3 <= k < 7 else xy[1:]  # marker 0 hidden for 4 frames
        d = det(R.render(shown, np.full(len(shown), 2500.0), 1.5, rng))
        modes.append(det.mode)
        found0.append(np.linalg.norm(d.xy - xy[0], axis=1).min(initial=np.inf) < 0.1)
    # Frame 3: marker 0 vanishes from a track observed on frame 2 -> full pass then; frames 4-5
    # its track coasts (no more full passes); frame 6: the frame after it died.
    assert modes[:7] == ["full", "windows", "windows", "full", "windows", "windows", "full"]
    assert det.loss_frames == 1
    # Back on frame 7, away from any track: the band reaches it within band_frames frames.
    first = 7 + found0[7:].index(True)
    assert first < 7 + det.band_frames, found0
    assert all(found0[first:])
    assert modes.count("full") <= 5  # frames 0, 3, 6, then every full_every


def test_marker_that_jumps_out_of_its_window_is_found_on_the_same_frame():
    rng = np.random.default_rng(22)
    pts = spread_points(rng, 6, margin=80, gap=60)
    det = CameraDetector("c", full_every=100)
    for k in range(4):
        det(R.render(pts, np.full(6, 2500.0), 1.5, rng))
    moved = pts.copy()
    moved[2] += (25.0, -14.0)  # far outside its 15 px window and the track's search range
    d = det(R.render(moved, np.full(6, 2500.0), 1.5, rng))
    assert det.mode == "full" and det.loss_frames == 1
    assert np.linalg.norm(d.xy - moved[2], axis=1).min() < 0.1
    d = det(R.render(moved, np.full(6, 2500.0), 1.5, rng))  # its old track now coasts: windows again
    assert det.mode == "windows" and np.linalg.norm(d.xy - moved[2], axis=1).min() < 0.1


def test_wand_at_10_hz_tracked_finds_what_full_frame_finds():
    """Slow frame rate, fast wand: markers leave their windows between frames (the detector of
    the last commit without band and fresh-loss pass found 89 % of these)."""
    rate = 10.0
    scene = Scene.calibration(seed=4)
    cams = ring_layout(2, seed=4)
    times = 0.5 + np.arange(120) / rate
    variants = {"default tracking": lambda name: CameraDetector(name),
                "tracking at 10 Hz": lambda name: CameraDetector(name, track=TrackParams(model=KalmanModel(dt=1 / rate)))}
    dets = {k: [make(c.name) for c in cams] for k, make in variants.items()}
    both, tracked = 0, dict.fromkeys(variants, 0)
    for _, images, truths in render_take(scene, cams, times, seed=4):
        for c, (img, truth) in enumerate(zip(images, truths)):
            got = {k: d[c](img) for k, d in dets.items()}
            lone = truth.visible & (truth.nearest_px > 8) & np.all(np.isfinite(truth.xy), axis=1)
            full = detect_blobs(img)
            for xy in truth.xy[lone]:
                if np.linalg.norm(full.xy - xy, axis=1).min(initial=np.inf) < 0.5:
                    both += 1
                    for k, g in got.items():
                        tracked[k] += np.linalg.norm(g.xy - xy, axis=1).min(initial=np.inf) < 0.5
    assert both > 1000
    for k, n in tracked.items():
        assert n >= 0.995 * both, (k, n, both)
    for det in dets["tracking at 10 Hz"]:
        assert det.frames - det.full_frames >= 0.5 * det.frames  # windows carried most of the take
