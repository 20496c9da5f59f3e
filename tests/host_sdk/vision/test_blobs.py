"""Full-frame detection against exact ground truth from hw_mocks.render.SpotRenderer.

Static spot truth is its position; a blurred spot's truth is the mean of its path (what the
renderer integrates over the exposure).
"""

import numpy as np
import pytest

from host_sdk.vision import (EDGE, MERGED, NOT_ROUND, REJECTED, SATURATED, SMEAR, TOO_LARGE, TOO_SMALL, BlobParams,
                             CameraDetector, VisionError, detect_blobs, estimate_background)
from hw_mocks.render import Sensor, SpotRenderer, blur_steps
from hw_mocks.spots import spread_points

R = SpotRenderer()


def match(found, truth):
    """Pairs each truth point with its nearest detection: (errors (T, 2), detections used per truth)."""
    d = np.linalg.norm(found[:, None, :] - truth[None, :, :], axis=2)
    i = d.argmin(axis=0)
    return found[i] - truth, np.bincount(i, minlength=len(found))


def static_paths(xy, steps):
    return np.repeat(np.asarray(xy, float)[:, None, :], steps, axis=1)


def test_static_spots_sub_pixel_on_the_default_sensor():
    rng = np.random.default_rng(1)
    errs = []
    for _ in range(6):
        pts = spread_points(rng, 40)
        img = R.render(pts, rng.uniform(1500, 3000, len(pts)), 1.5, rng)
        assert img.max() < 255
        det = detect_blobs(img, camera="c0", seq=7)
        assert det.camera == "c0" and det.seq == 7
        assert len(det.xy) == len(pts)  # no missed and no false markers
        e, used = match(det.xy, pts)
        assert (used == 1).all()
        assert (det.flags == 0).all()
        assert np.all(det.roundness > 0.85) and np.all(det.size >= 20)
        errs.append(e)
    e = np.concatenate(errs)
    rms = np.sqrt(np.mean(np.sum(e ** 2, axis=1)))
    assert rms <= 0.03, rms
    assert np.all(np.abs(e.mean(axis=0)) < 0.01)  # no pull towards pixel centres or one side


def test_motion_blurred_spots_centroid_is_the_path_mean():
    rng = np.random.default_rng(2)
    errs = []
    for _ in range(6):
        p0 = spread_points(rng, 40, margin=16, gap=24)
        v = rng.normal(size=(40, 2))
        v *= rng.uniform(0, 6, (40, 1)) / np.linalg.norm(v, axis=1, keepdims=True)  # up to 6 px travel
        S = blur_steps(6, 1.5)
        paths = p0[:, None, :] + ((np.arange(S) + 0.5) / S - 0.5)[None, :, None] * v[:, None, :]
        img = R.render(paths, rng.uniform(1500, 3000, 40), 1.5, rng)
        det = detect_blobs(img)
        truth = paths.mean(axis=1)
        assert len(det.xy) == 40
        e, used = match(det.xy, truth)
        assert (used == 1).all()
        errs.append(e)
    e = np.concatenate(errs)
    assert np.sqrt(np.mean(np.sum(e ** 2, axis=1))) <= 0.1


def _scene(rng):
    """Markers, two stray non-round smears, a saturated smear and two merged spots, in one render."""
    S = 40
    t = np.linspace(0, 1, S)[:, None]

    def line(a, b):
        return np.asarray(a, float) + (np.asarray(b, float) - a) * t

    markers = np.array([[200.3, 150.7], [700.0, 100.2], [1100.6, 650.1], [450.2, 520.9], [80.5, 700.4],
                        [1200.1, 90.8]])
    pair = np.array([[900.0, 300.0], [904.6, 300.7]])
    paths = np.concatenate([static_paths(markers, S), static_paths(pair, S),
                            np.stack([line([300, 200], [330, 206]),  # a reflection streak
                                      line([100, 600], [112, 600]),  # a short one
                                      line([600, 400], [625, 400])])])  # saturated smear
    flux = np.r_[rng.uniform(1500, 3000, 6), 2500, 2500, 3000, 3000, 60000]
    sigma = np.r_[np.full(8, 1.5), 1.2, 1.0, 1.5]
    return R.render(paths, flux, sigma, rng), markers, pair


def test_scene_rejects_smears_and_flags_merged_pair():
    rng = np.random.default_rng(3)
    img, markers, pair = _scene(rng)
    assert img.max() == 255  # the smear did saturate
    det = detect_blobs(img)
    assert len(det.xy) == len(markers) + 1
    merged = det.flags & MERGED != 0
    assert merged.sum() == 1
    assert np.linalg.norm(det.xy[merged][0] - pair.mean(axis=0)) < 0.5  # between the pair
    e, used = match(det.xy[~merged], markers)
    assert (used == 1).all() and np.abs(e).max() < 0.1
    assert (det.flags[~merged] == 0).all()
    # The rejected blobs are the three smears, each for the right reason.
    allb = detect_blobs(img, keep_rejected=True)
    rej = allb.flags & REJECTED != 0
    assert rej.sum() == 3
    smear = allb.xy[rej][:, 0] > 550
    assert (allb.flags[rej][smear] & SMEAR != 0).all() and (allb.flags[rej][smear] & SATURATED != 0).all()
    assert (allb.flags[rej][~smear] & NOT_ROUND != 0).all()


def test_round_saturated_marker_is_kept_and_flagged():
    rng = np.random.default_rng(4)
    img = R.render(np.array([[640.3, 400.6]]), np.array([40000.0]), 1.8, rng)
    assert img.max() == 255
    det = detect_blobs(img)
    assert len(det.xy) == 1 and det.flags[0] & SATURATED
    assert np.linalg.norm(det.xy[0] - (640.3, 400.6)) < 0.1  # a flat top is still symmetric


def test_size_limits_and_frame_edge():
    rng = np.random.default_rng(5)
    pts = np.array([[300.0, 300.0], [900.0, 400.0], [0.4, 500.2], [640.0, 200.0]])
    img = R.render(pts, np.array([2500, 60000, 2500, 100]), np.array([1.5, 7.0, 1.5, 0.4]), rng)
    img[700, 700] = 200  # a hot pixel
    allb = detect_blobs(img, keep_rejected=True)
    kept = detect_blobs(img)
    near = lambda d, p: np.linalg.norm(d.xy - p, axis=1).min() < 1.0  # noqa: E731
    assert near(kept, pts[0])
    big = np.linalg.norm(allb.xy - pts[1], axis=1) < 1.0
    assert big.sum() == 1 and allb.flags[big][0] & TOO_LARGE and not near(kept, pts[1])
    edge = np.linalg.norm(kept.xy - pts[2], axis=1) < 1.5
    assert edge.sum() == 1 and kept.flags[edge][0] & EDGE
    hot = np.linalg.norm(allb.xy - (700, 700), axis=1) < 1.0
    assert (allb.flags[hot] & TOO_SMALL != 0).all() and not near(kept, (700, 700))
    assert len(kept.xy) == 2


@pytest.mark.parametrize("shape", ["plus", "bar"])
def test_smallest_guaranteed_marker_is_found_anywhere(shape):
    """A blob min_diameter_px rows tall of min_area pixels, at every row phase of the coarse scan,
    at the frame's four edges and corners and inside: full frame finds it, exactly where it is,
    and the tracked detector's rolling band finds one that appears within band_frames frames."""
    p = BlobParams()
    d = p.min_diameter_px
    blob = {"plus": np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]]), "bar": np.ones((d, 2), int)}[shape]
    assert blob.shape[0] == d and blob.sum() >= p.min_area
    H, W = 64, 96
    yy, xx = np.nonzero(blob)
    rows = [0, 1, 2, 30, 31, 32, H - d - 1, H - d]  # every phase of the row_step, top and bottom edges
    cols = [0, 1, 47, W - blob.shape[1]]
    for y0 in rows:
        for x0 in cols:
            img = np.full((H, W), 10, np.uint8)
            img[y0 + yy, x0 + xx] = 60
            det = detect_blobs(img)
            assert len(det.xy) == 1, (y0, x0)
            np.testing.assert_allclose(det.xy[0], (x0 + xx.mean(), y0 + yy.mean()), atol=1e-9)
            assert bool(det.flags[0] & EDGE) == (y0 == 0 or x0 == 0 or y0 + d == H or x0 + blob.shape[1] == W)
            # The band: tracks on a marker far away, then the small one shows up.
            cd = CameraDetector("c", full_every=1000)
            anchor = img.copy()
            anchor[y0 + yy, x0 + xx] = 10
            anchor[(y0 + 30) % (H - 8) + 2:(y0 + 30) % (H - 8) + 6, (x0 + 48) % (W - 8) + 2:(x0 + 48) % (W - 8) + 6] = 80
            cd(anchor)
            both = np.maximum(anchor, img)
            hits = []
            for _ in range(cd.band_frames):
                got = cd(both)
                assert cd.mode == "windows"
                hits.append(np.abs(got.xy - (x0 + xx.mean(), y0 + yy.mean())).max(axis=1).min(initial=np.inf) < 1e-9)
            assert any(hits), (y0, x0, shape)


def test_markers_closer_than_a_window_are_all_found():
    rng = np.random.default_rng(6)
    pts = np.array([[500.2, 300.1], [509.0, 302.4], [504.0, 309.6], [800.0, 300.0], [806.0, 313.0]])
    img = R.render(pts, np.array([3000, 1800, 2500, 2500, 2500.0]), 1.2, rng)
    det = detect_blobs(img)
    assert len(det.xy) == len(pts)
    e, used = match(det.xy, pts)
    assert (used == 1).all() and np.abs(e).max() < 0.15


def test_big_spot_reaching_past_the_window_is_measured_whole():
    rng = np.random.default_rng(7)
    img = R.render(np.array([[400.7, 300.2]]), np.array([12000.0]), 3.2, rng)
    det = detect_blobs(img)
    assert len(det.xy) == 1 and det.size[0] > 15 ** 2 / 2
    assert np.linalg.norm(det.xy[0] - (400.7, 300.2)) < 0.05


def test_background_estimate_is_robust():
    rng = np.random.default_rng(8)
    s = Sensor(black_dn=9.3, read_noise_dn=2.0)
    img = SpotRenderer(s).render(spread_points(rng, 40), np.full(40, 3000.0), 1.5, rng)
    img[:, :300] = 250  # a quarter of the frame blown out
    bg, noise = estimate_background(img)
    assert abs(bg - 9.3) < 0.25 and abs(noise - 2.0) < 0.3


def test_no_markers_gives_empty_detections():
    img = R.render(np.zeros((0, 1, 2)), np.zeros(0), 1.5, np.random.default_rng(9))
    det = detect_blobs(img)
    assert det.xy.shape == (0, 2) and det.flags.shape == (0,)


@pytest.mark.parametrize("bad", [np.zeros((800, 1280), np.float32), np.zeros((800, 1280, 3), np.uint8),
                                 np.zeros((8, 8), np.uint8), [[1, 2], [3, 4]]])
def test_bad_frames_get_a_clear_error(bad):
    with pytest.raises(VisionError, match="uint8|too small"):
        detect_blobs(bad)


def test_bad_params_get_a_clear_error():
    with pytest.raises(VisionError, match="window_px"):
        BlobParams(window_px=14)
    with pytest.raises(VisionError, match="7..31"):
        BlobParams(window_px=33)  # the widened window would not fit the kernels' 63-bit rows
    with pytest.raises(VisionError, match="min_area"):
        BlobParams(min_area=50, max_area=10)
