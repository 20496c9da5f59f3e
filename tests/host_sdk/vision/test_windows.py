"""Window mode and the per-camera detector, against full-frame detection and rendered truth."""

import threading

import numpy as np
import pytest

from host_sdk.vision import (MERGED, CameraDetector, RigDetector, VisionError, detect_blobs, detect_in_windows,
                             estimate_background)
from hw_mocks.render import SpotRenderer
from sync.types import Frame

from hw_mocks.spots import spread_points

R = SpotRenderer()


def test_windows_find_what_full_frame_finds():
    rng = np.random.default_rng(10)
    pts = spread_points(rng, 40)
    img = R.render(pts, rng.uniform(1500, 3000, 40), 1.5, rng)
    full = detect_blobs(img)
    pred = pts + rng.uniform(-2.5, 2.5, pts.shape)  # predictions up to 2.5 px off
    win, src = detect_in_windows(img, pred, *estimate_background(img))
    assert len(win.xy) == 40 and sorted(src) == list(range(40))
    # Each window reports its own marker, measured exactly as the full-frame pass measures it.
    np.testing.assert_array_less(np.linalg.norm(win.xy - pts[src], axis=1), 0.1)
    order = np.argmin(np.linalg.norm(full.xy[:, None] - win.xy[None], axis=2), axis=0)
    np.testing.assert_allclose(win.xy, full.xy[order], atol=1e-4)
    np.testing.assert_array_equal(win.size, full.size[order])


def test_window_takes_the_blob_nearest_its_prediction():
    rng = np.random.default_rng(11)
    pts = np.array([[300.0, 300.0], [308.5, 302.0]])  # both inside one 15 px window
    img = R.render(pts, np.array([1500.0, 3000.0]), 1.3, rng)
    bg = estimate_background(img)
    for k in range(2):
        det, src = detect_in_windows(img, pts[k:k + 1] + (0.8, -0.6), *bg)
        assert len(det.xy) == 1 and np.linalg.norm(det.xy[0] - pts[k]) < 0.1


def test_empty_nan_and_off_frame_predictions_give_nothing():
    rng = np.random.default_rng(12)
    img = R.render(np.array([[640.0, 400.0]]), np.array([2500.0]), 1.5, rng)
    bg = estimate_background(img)
    pred = np.array([[100.0, 100.0], [np.nan, 400.0], [-30.0, 10.0], [640.6, 399.2], [641.0, 400.5]])
    det, src = detect_in_windows(img, pred, *bg)
    assert len(det.xy) == 1 and src[0] == 3  # two windows on one marker: one detection, the first window's
    with pytest.raises(VisionError, match=r"\(K, 2\)"):
        detect_in_windows(img, np.zeros(4), *bg)


def walk(rng, n=12, frames=60, v=300.0):
    """n markers moving on smooth curves at up to v px/s, 120 Hz: (frames, n, 2)."""
    p0 = spread_points(rng, n, margin=80, gap=40)
    t = np.arange(frames)[:, None] / 120
    ph = rng.uniform(0, 2 * np.pi, n)
    return p0[None] + (v / 8) * np.stack([np.sin(8 * t + ph), np.cos(5 * t + ph)], axis=-1)


def test_camera_detector_windows_while_tracked_and_keeps_ids():
    rng = np.random.default_rng(13)
    path = walk(rng)
    det = CameraDetector("c", full_every=25)
    modes, ids = [], []
    for k, xy in enumerate(path):
        img = R.render(xy, np.full(len(xy), 2500.0), 1.5, rng)
        d = det(Frame("c", 100 + k, 0, 0, img))
        assert d.camera == "c" and d.seq == 100 + k and len(d.xy) == len(xy)
        assert np.abs(np.sort(d.xy[:, 0]) - np.sort(xy[:, 0])).max() < 0.1
        modes.append(det.mode)
        t = det.tracks
        assert t.observed.all() and len(t.ids) == len(xy)
        ids.append(t.ids[np.argsort(t.detection)][np.argmin(np.linalg.norm(d.xy[:, None] - xy[None], axis=2), axis=0)])
    assert modes[0] == "full" and modes[25] == "full" and modes[50] == "full"
    assert modes.count("full") == 3  # windows on every other frame
    assert (np.array(ids) == ids[0]).all()  # every marker keeps its id


def test_merged_blob_does_not_feed_the_tracks():
    rng = np.random.default_rng(15)
    pts = np.array([[400.0, 300.0], [404.5, 300.5], [800.0, 500.0]])
    det = CameraDetector("c")
    d = det(R.render(pts, np.full(3, 2500.0), 1.5, rng))
    merged = (d.flags & MERGED) != 0
    assert merged.sum() == 1 and len(det.tracks.ids) == 1  # only the lone marker starts a track
    assert det.tracks.detection[0] == np.flatnonzero(~merged)[0]


def test_frame_without_image_is_a_clear_error():
    with pytest.raises(VisionError, match="no image"):
        CameraDetector("c")(Frame("c", 1, 0, 0, None))
    with pytest.raises(VisionError, match="full_every"):
        CameraDetector("c", full_every=0)


def test_rig_detector_keeps_each_cameras_tracks_apart_across_threads():
    rng = np.random.default_rng(16)
    paths = {"a": walk(rng, n=5, frames=20), "b": walk(rng, n=8, frames=20)}
    clips = {c: [R.render(xy, np.full(len(xy), 2500.0), 1.5, rng) for xy in p] for c, p in paths.items()}
    rig = RigDetector()
    out = {}

    def grab(cam):
        out[cam] = [rig(Frame(cam, k, 0, 0, img)) for k, img in enumerate(clips[cam])]

    threads = [threading.Thread(target=grab, args=(c,)) for c in clips]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for cam, dets in out.items():
        solo = CameraDetector(cam)
        for k, d in enumerate(dets):  # the same as one camera's detector alone
            ref = solo(Frame(cam, k, 0, 0, clips[cam][k]))
            assert d.camera == cam and np.array_equal(d.xy, ref.xy)
        assert len(rig.cameras[cam].tracks.ids) == len(paths[cam][0])
    with pytest.raises(VisionError, match="Frame"):
        rig(clips["a"][0])


def test_blob_at_the_window_border_is_measured_again_whole():
    rng = np.random.default_rng(17)
    pts = spread_points(rng, 20, margin=40, gap=40)
    img = R.render(pts, np.full(20, 2500.0), 1.5, rng)
    off = rng.choice([-1, 1], (20, 2)) * rng.uniform(4.5, 6.0, (20, 2))  # the blob reaches the 15 px window's edge
    det, src = detect_in_windows(img, pts + off, *estimate_background(img))
    assert len(det.xy) == 20
    full = detect_blobs(img)
    order = np.argmin(np.linalg.norm(full.xy[:, None] - det.xy[None], axis=2), axis=0)
    np.testing.assert_allclose(det.xy, full.xy[order], atol=1e-4)  # the widened window saw all of it
    np.testing.assert_array_less(np.linalg.norm(det.xy - pts[src], axis=1), 0.1)
