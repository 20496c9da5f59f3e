"""Rendered views of the scene: spots at the camera model's projections, blur, occlusion, strays."""

import numpy as np
import pytest

from host_sdk.geometry.camera import CameraModel
from hw_mocks.render import Sensor
from hw_mocks.scene import Scene, SceneError, StaticMarkers, ring_layout
from hw_mocks.scene_render import Optics, SceneRenderer, render_take, render_view, view_truth

STRONG = (-0.38, 0.16, 0.0025, -0.0018, -0.03)  # far more than the default lens: a wrong model shows


def _camera(dist=STRONG, eye=(0.3, -3.5, 1.4)):
    return CameraModel.look_at("c", (1280, 800), 800.0, eye, (0.0, 0.0, 1.0), dist=dist, principal=(647.3, 396.8))


def _grid_points(cam, n=(9, 6), margin=50):
    """Static world points 3-3.5 m away whose projections tile the image (corners included) at
    random sub-pixel places."""
    w, h = cam.size
    u, v = np.meshgrid(np.linspace(margin, w - margin, n[0]), np.linspace(margin, h - margin, n[1]))
    uv = np.column_stack([u.ravel(), v.ravel()]) + np.random.default_rng(11).uniform(-0.5, 0.5, (u.size, 2))
    rays = cam.undistort_points(uv)
    depth = np.linspace(3.0, 3.5, rays.shape[0])
    xc = np.column_stack([rays * depth[:, None], depth])
    return (xc - cam.t) @ cam.R  # camera -> world


def _centroids(img, xy, black, radius):
    """Intensity-weighted centroids (K, 2) of the spots at xy in windows of the given radius."""
    out = []
    for x, y in xy:
        x0, y0 = int(round(x)), int(round(y))
        win = img[y0 - radius:y0 + radius + 1, x0 - radius:x0 + radius + 1].astype(float) - black
        win[win < 3] = 0  # read noise off: a few DN above black
        yy, xx = np.mgrid[y0 - radius:y0 + radius + 1, x0 - radius:x0 + radius + 1]
        out.append([(win * xx).sum() / win.sum(), (win * yy).sum() / win.sum()])
    return np.array(out)


NO_STRAYS = Optics(n_strays=0, flux_1m=1.8e4)  # bright, unsaturated spots at 3-3.5 m


def test_static_spots_land_on_the_distorted_projections():
    cam = _camera()
    X = _grid_points(cam)
    scene = Scene([StaticMarkers(X)])
    img, truth = render_view(cam, scene, 0.0, 500e-6, rng=np.random.default_rng(3), optics=NO_STRAYS)
    assert truth.visible.all() and truth.steps >= 1
    assert img.max() < 255  # unsaturated spots: the centroid is the PSF's mean
    ref = cam.project(X)
    np.testing.assert_allclose(truth.xy, ref, atol=1e-9)
    c = _centroids(img, ref, Sensor().black_dn, 7)
    err = np.linalg.norm(c - ref, axis=1)
    assert np.sqrt(np.mean(err ** 2)) < 0.05
    # The same points without the lens's distortion are pixels away: the test sees the model.
    nodist = CameraModel(cam.name, cam.size, cam.K, np.zeros(5), cam.R, cam.t).project(X)
    assert np.sqrt(np.mean(np.sum((nodist - ref) ** 2, axis=1))) > 5.0


def test_moving_spot_is_smeared_along_its_path_and_centred_on_the_mean_projection():
    cam = _camera()
    X0 = _grid_points(cam, n=(3, 2), margin=200)

    class Sliding(StaticMarkers):
        def positions_at(self, t):
            t = np.asarray(t, float)
            return self.points + np.multiply.outer(t, np.array([12.0, 0.0, 0.0]))[..., None, :]  # 12 m/s along x

    scene = Scene([Sliding(X0)])
    t0, t1 = 0.0, 2e-3
    img, truth = render_view(cam, scene, t0, t1, rng=np.random.default_rng(5), optics=NO_STRAYS)
    ends = cam.project(scene.markers_at(np.array([t0, t1])))
    travel = np.linalg.norm(ends[1] - ends[0], axis=1)
    assert travel.min() > 3 and truth.steps >= 8
    fine = cam.project(scene.markers_at(np.linspace(t0, t1, 2001))).mean(axis=0)
    np.testing.assert_allclose(truth.xy, fine, atol=0.02)  # truth = exposure-mean projection
    c = _centroids(img, truth.xy, Sensor().black_dn, 12)
    # A smeared spot spreads its light over more noisy pixels: a looser bound than a still one's.
    assert np.sqrt(np.mean(np.sum((c - truth.xy) ** 2, axis=1))) < 0.1
    # Smeared: the second moment along the motion exceeds the one across it.
    # (variance along = sigma² + travel²/12, across = sigma²).
    m = int(np.argmax(travel))
    x0, y0 = np.round(truth.xy[m]).astype(int)
    win = img[y0 - 12:y0 + 13, x0 - 12:x0 + 13].astype(float) - Sensor().black_dn
    win[win < 3] = 0
    yy, xx = np.mgrid[-12:13, -12:13]
    assert (win * (xx - (c[m, 0] - x0)) ** 2).sum() > 2 * (win * (yy - (c[m, 1] - y0)) ** 2).sum()
    _, still = render_view(cam, scene, t0, t1, blur=False, optics=NO_STRAYS)
    assert still.steps == 1


def test_marker_behind_a_capsule_is_not_drawn():
    cam = _camera(dist=(0, 0, 0, 0, 0), eye=(0.0, -4.0, 1.0))
    hidden, seen = np.array([0.0, 1.0, 1.0]), np.array([0.4, 1.0, 1.0])
    # A vertical 'arm' 1 m in front of the hidden marker, on its line of sight.
    pole = (np.array([[0.0, 0.0, 0.5]]), np.array([[0.0, 0.0, 1.5]]), np.array([0.05]))
    scene = Scene([StaticMarkers([hidden, seen], ["HID", "SEEN"]),
                   StaticMarkers(np.zeros((0, 3)), [], capsules=pole)])
    img, truth = render_view(cam, scene, 0.0, 5e-4, rng=np.random.default_rng(0), optics=NO_STRAYS)
    np.testing.assert_array_equal(truth.occluded, [True, False])
    np.testing.assert_array_equal(truth.visible, [False, True])
    for xy, lit in ((truth.xy[0], False), (truth.xy[1], True)):
        x, y = np.round(xy).astype(int)
        peak = img[y - 3:y + 4, x - 3:x + 4].max()
        assert (peak > 40) == lit, (xy, peak)
    # Without the pole the same marker is drawn.
    _, free = render_view(cam, Scene([StaticMarkers([hidden, seen], ["HID", "SEEN"])]), 0.0, 5e-4, optics=NO_STRAYS)
    assert free.visible.all()


def test_body_occlusion_matches_the_image():
    """On the walker, every visible marker has a spot and every hidden one in view has none."""
    scene = Scene.default(lframe=False)
    cams = ring_layout(4)
    hidden_total = 0
    for cam in cams:
        img, truth = render_view(cam, scene, 2.0, 2.0005, rng=np.random.default_rng(1), optics=NO_STRAYS)
        assert truth.visible.sum() > 20
        xy = truth.xy
        for m in range(scene.n_markers):
            if not np.isfinite(xy[m]).all() or not cam.in_image(xy[m], margin=4):
                continue
            others = np.delete(xy[truth.visible], np.flatnonzero(np.flatnonzero(truth.visible) == m), axis=0)
            near = np.min(np.linalg.norm(others - xy[m], axis=1)) if len(others) else np.inf
            if truth.visible[m]:
                assert truth.nearest_px[m] == pytest.approx(near)  # no strays here: markers only
            if near < 8:
                continue  # another spot nearby: the pixel test would see that one
            x, y = np.round(xy[m]).astype(int)
            peak = int(img[y - 2:y + 3, x - 2:x + 3].max())
            if truth.visible[m]:
                assert peak > 60, (cam.name, scene.labels[m], peak)
            else:
                hidden_total += truth.occluded[m]
                assert peak < 20, (cam.name, scene.labels[m], peak)
    assert hidden_total > 5  # the body does hide markers from some cameras


def test_stray_reflections_are_bright_spots_that_are_not_markers():
    cam = ring_layout(1)[0]
    scene = Scene([StaticMarkers(np.zeros((0, 3)), [])])
    img, truth = render_view(cam, scene, 1.0, 1.0005, optics=Optics(n_strays=4))
    assert truth.strays_xy.shape == (4, 2)
    for x, y in np.round(truth.strays_xy).astype(int):
        assert img[y - 2:y + 3, x - 2:x + 3].max() > 60
    # Same seed, same camera: the same reflections a minute later, a few pixels on at most.
    _, later = render_view(cam, scene, 61.0, 61.0005, optics=Optics(n_strays=4))
    assert np.abs(later.strays_xy - truth.strays_xy).max() < 8.1
    dark, none = render_view(cam, scene, 1.0, 1.0005, optics=Optics(n_strays=4), strays=False)
    assert none.strays_xy.shape == (0, 2) and dark.max() < 30


def test_render_take_and_the_mock_camera_callback_agree_on_time():
    scene = Scene.default()
    cams = ring_layout(2)
    times = [0.5, 0.5 + 1 / 120]
    out = list(render_take(scene, cams, times, exposure_s=500e-6))
    assert [t for t, _, _ in out] == times
    assert out[0][1][0].shape == (800, 1280) and len(out[0][2]) == 2
    # A take rendered in pieces is the same take.
    second = next(render_take(scene, cams, times[1:], exposure_s=500e-6, first=1))
    np.testing.assert_array_equal(second[1][1], out[1][1][1])
    assert not np.array_equal(out[0][1][0], out[1][1][0])
    r = SceneRenderer(scene, cams[1], t_origin=0.5)
    # Strobe 1 at 120 Hz, exposure 20..520 µs after its edge.
    t0, t1 = r.exposure_times(1, 20_000, 520_000, round(1e9 / 120))
    assert t0 == pytest.approx(0.5 + 1 / 120 + 20e-6, abs=1e-9) and t1 - t0 == pytest.approx(500e-6)
    img = r(1, 20_000, 520_000, round(1e9 / 120), np.random.default_rng(0))
    truth, _ = view_truth(cams[1], scene, t0, t1)
    x, y = np.round(truth.xy[truth.visible][0]).astype(int)
    assert img.shape == (800, 1280) and img[y - 2:y + 3, x - 2:x + 3].max() > 60


def test_bad_exposure_and_sensor_are_clear_errors():
    cam = ring_layout(1)[0]
    scene = Scene.default()
    with pytest.raises(SceneError, match="exposure"):
        render_view(cam, scene, 1.0, 0.5)
    with pytest.raises(SceneError, match="does not match"):
        render_view(cam, scene, 0.0, 1e-3, sensor=Sensor(width=640, height=480))
