"""What one camera of the rig records of the synthetic scene during one exposure.

    image, truth = render_view(camera, scene, t0, t1)          # one frame, (H, W) uint8
    for t, images, truths in render_take(scene, cameras, times): ...   # offline, ahead of time
    SimRig(..., scene=scene)                                    # mock cameras film it live

Image model (``hw_mocks.render.SpotRenderer``): each marker is a spot whose PSF is the
marker's disc (a disc of diameter D px has a per-axis spread of D/4) convolved with the
lens's blur; its flux falls with the square of the distance and grows with the marker's
area. Motion blur: the marker is sampled at S instants, the midpoints of S equal parts of
[t0, t1] (S from the spot's travel, ``blur_steps``), each instant projected through the
camera model (distortion included), and the spot averaged along that path. A marker is drawn
when it exists, is in front of the camera, inside the lens's usable field (points beyond
the radius where the distortion polynomial folds back are not imaged), and not hidden by
a body capsule at the exposure's middle. A few stray reflections per camera (seeded by the
camera's name: fixed bright spots that drift a few pixels over tens of seconds) are added;
they are not markers, and the truth lists them apart.

Speed (one core, 1280x800, 42 markers, measured on the project's shared 2-core VM under a
load of ~2): ~640 frames/s with motion blur, ~760 without, about 1.5 ms a frame, of which
~0.55 ms is the truth (projection, occlusion) and ~0.6 ms the spots. 8 cameras at 120 Hz
need 960 frames/s, so a live ``SimRig(scene=...)`` of that size falls behind on such a
machine (frames keep their modelled timestamps, they only arrive late: p50 0.9 s behind at
8 x 120 Hz, 0.5 s at 8 x 60 Hz); 240 frames/s (4 cameras at 60 Hz, 2 at 120 Hz) keep up
(p50 3-7 ms after their modelled arrival). For full-size takes render offline with ``render_take``.
"""

from __future__ import annotations

import dataclasses
import functools
import zlib
from dataclasses import dataclass
from typing import Iterator, Sequence

import numpy as np

from host_sdk.geometry.camera import CameraModel
from hw_mocks.render import Sensor, SpotRenderer, blur_steps
from hw_mocks.scene.motion import SceneError
from hw_mocks.scene.occlusion import occluded
from hw_mocks.scene.scene import Scene

__all__ = ["Optics", "ViewTruth", "render_view", "view_truth", "render_take", "SceneRenderer"]


@dataclass(frozen=True)
class Optics:
    """How bright and how wide a marker's spot is. flux_1m: DN of a 14 mm marker at 1 m."""

    flux_1m: float = 1.5e4
    reference_radius_m: float = 0.007
    lens_sigma_px: float = 0.8
    n_strays: int = 3
    stray_flux: tuple[float, float] = (1500.0, 5000.0)
    max_steps: int = 24  # motion-blur instants per exposure, at most


@dataclass
class ViewTruth:
    """Ground truth of one rendered view, per scene marker (M) and per stray reflection (K).

    xy (M, 2) px: mean of the marker's projected path over the exposure (what a centroid of
    its spot measures); NaN where it is not in front of the camera. xyz (M, 3) m: its mean
    world position. visible (M,): drawn and centred inside the image. occluded (M,): hidden
    by the body. sigma_px, flux_dn (M,): the spot drawn. nearest_px (M,): distance to the
    closest other drawn spot, marker or stray (inf if none): spots closer than a few sigma
    merge into one blob. strays_xy (K, 2) px.
    """

    camera: str
    t0: float
    t1: float
    labels: list[str]
    xy: np.ndarray
    xyz: np.ndarray
    visible: np.ndarray
    occluded: np.ndarray
    sigma_px: np.ndarray
    flux_dn: np.ndarray
    strays_xy: np.ndarray
    steps: int
    nearest_px: np.ndarray


# The lens's usable field: a margin inside the distortion's fold radius.
_FIELD = 0.95


class _Strays:
    """A camera's stray reflections: K spots at seeded places, drifting on slow small circles."""

    def __init__(self, name: str, size: tuple[int, int], optics: Optics, seed: int):
        rng = np.random.default_rng(zlib.crc32(f"strays-{seed}-{name}".encode()))
        k = optics.n_strays
        w, h = size
        self.xy = np.column_stack([rng.uniform(20, w - 20, k), rng.uniform(20, h - 20, k)])
        self.radius = rng.uniform(0, 4, k)
        self.omega = rng.uniform(-1, 1, k) * 2 * np.pi / 60  # a turn a minute at most
        self.phase = rng.uniform(0, 2 * np.pi, k)
        self.flux = rng.uniform(*optics.stray_flux, k)
        self.sigma = rng.uniform(0.9, 2.0, k)

    def at(self, t: np.ndarray) -> np.ndarray:
        """times (S,) -> (K, S, 2) px."""
        a = self.phase[:, None] + self.omega[:, None] * np.asarray(t)[None, :]
        return self.xy[:, None, :] + self.radius[:, None, None] * np.stack([np.cos(a), np.sin(a)], axis=-1)


@functools.lru_cache(maxsize=64)
def _strays(name: str, size: tuple[int, int], optics: Optics, seed: int) -> _Strays:
    return _Strays(name, size, optics, seed)


def _sample_times(t0: float, t1: float, steps: int) -> np.ndarray:
    return t0 + (t1 - t0) * (np.arange(steps) + 0.5) / steps


def view_truth(camera: CameraModel, scene: Scene, t0: float, t1: float, *, blur: bool = True,
               optics: Optics = Optics(), seed: int = 0) -> tuple[ViewTruth, np.ndarray]:
    """The truth of a view and the (M, S, 2) px paths of the markers to draw (NaN: not drawn)."""
    if not (np.isfinite(t0) and np.isfinite(t1) and t1 >= t0):
        raise SceneError(f"exposure [{t0}, {t1}] s must be finite with t1 >= t0")
    tm = 0.5 * (t0 + t1)
    if blur and t1 > t0:
        # Two instants first; their spacing is half the travel over the exposure. Most
        # exposures need no more than these two (blur_steps), the fast ones get resampled.
        steps = 2
        times = _sample_times(t0, t1, steps)
        X = scene.markers_at(times)
        uv, xc = camera.project_with_camera(X, field=_FIELD)
        travel = 2 * np.nanmax(np.linalg.norm(uv[1] - uv[0], axis=-1), initial=0.0)
        need = int(min(max(blur_steps(travel, optics.lens_sigma_px), 2), optics.max_steps))
        if need > steps:
            steps = need
            times = _sample_times(t0, t1, steps)
            X = scene.markers_at(times)
            uv, xc = camera.project_with_camera(X, field=_FIELD)
    else:
        steps = 1
        X = scene.markers_at(np.array([tm]))  # (1, M, 3)
        uv, xc = camera.project_with_camera(X, field=_FIELD)
    paths = np.swapaxes(uv, 0, 1).copy()  # (M, S, 2)
    drawn = np.all(np.isfinite(paths), axis=(1, 2))
    Xm = X.mean(axis=0)
    a, b, r = scene.capsules_at(tm)
    exists = np.all(np.isfinite(Xm), axis=1)
    occ = occluded(camera.center, np.where(exists[:, None], Xm, 0.0), a, b, r) & exists
    drawn &= ~occ
    with np.errstate(invalid="ignore"):
        xy = paths.mean(axis=1)
    depth = xc[..., 2].mean(axis=0)  # camera coordinates are affine in X: the mean's depth
    f = camera.K[0, 0]
    with np.errstate(invalid="ignore", divide="ignore"):
        diam = 2 * scene.radius * f / depth
        sigma = np.sqrt(optics.lens_sigma_px ** 2 + (diam / 4) ** 2)
        flux = optics.flux_1m * (scene.radius / optics.reference_radius_m) ** 2 / depth ** 2
    visible = drawn & camera.in_image(xy)
    paths[~drawn] = np.nan
    strays_xy = _strays(camera.name, camera.size, optics, seed).at(np.array([tm]))[:, 0] if optics.n_strays \
        else np.zeros((0, 2))
    spots = np.concatenate([xy[drawn], strays_xy])
    nearest = np.full(len(xy), np.inf)
    if len(spots) > 1:
        d = np.linalg.norm(xy[drawn][:, None] - spots[None], axis=-1)
        d[np.arange(drawn.sum()), np.arange(drawn.sum())] = np.inf
        nearest[drawn] = d.min(axis=1)
    truth = ViewTruth(camera.name, float(t0), float(t1), list(scene.labels), xy, Xm, visible, occ,
                      np.where(drawn, sigma, np.nan), np.where(drawn, flux, np.nan), strays_xy, steps, nearest)
    return truth, paths


@functools.lru_cache(maxsize=16)
def _renderer(sensor: Sensor, noise_seed: int) -> SpotRenderer:
    return SpotRenderer(sensor, noise_seed)


def _sensor_for(camera: CameraModel, sensor: Sensor | None) -> Sensor:
    if sensor is None:
        return Sensor(width=camera.size[0], height=camera.size[1])
    if (sensor.width, sensor.height) != tuple(camera.size):
        raise SceneError(f"sensor {sensor.width}x{sensor.height} does not match camera {camera.name}'s "
                         f"{camera.size[0]}x{camera.size[1]} model; give a Sensor of the camera's size")
    return sensor


def render_view(camera: CameraModel, scene: Scene, t0: float, t1: float, sensor: Sensor | None = None,
                rng: np.random.Generator | None = None, *, blur: bool = True, strays: bool = True,
                optics: Optics = Optics(), seed: int = 0) -> tuple[np.ndarray, ViewTruth]:
    """One exposure [t0, t1] s of camera on scene -> ((H, W) uint8 image, ViewTruth).

    sensor defaults to the camera's size with ``Sensor``'s noise; rng draws the frame's noise
    (default: seeded from t0, so a call is reproducible); seed picks the stray reflections.
    """
    sensor = _sensor_for(camera, sensor)
    if rng is None:
        rng = np.random.default_rng(zlib.crc32(f"{camera.name}-{t0!r}".encode()))
    if not strays:
        optics = dataclasses.replace(optics, n_strays=0)
    truth, paths = view_truth(camera, scene, t0, t1, blur=blur, optics=optics, seed=seed)
    flux, sigma = truth.flux_dn, truth.sigma_px
    if optics.n_strays:
        st = _strays(camera.name, camera.size, optics, seed)  # the ones truth.strays_xy lists
        times = _sample_times(t0, t1, paths.shape[1]) if paths.shape[1] > 1 else np.array([0.5 * (t0 + t1)])
        paths = np.concatenate([paths, st.at(times)])
        flux = np.concatenate([flux, st.flux])
        sigma = np.concatenate([sigma, st.sigma])
    image = _renderer(sensor, 0).render(paths, np.nan_to_num(flux), np.nan_to_num(sigma, nan=1.0), rng)
    return image, truth


def render_take(scene: Scene, cameras: Sequence[CameraModel], times: Sequence[float], exposure_s: float = 500e-6,
                sensor: Sensor | None = None, seed: int = 0, blur: bool = True, optics: Optics = Optics(),
                first: int = 0) -> Iterator[tuple[float, list[np.ndarray], list[ViewTruth]]]:
    """Offline rendering, ahead of time: for each exposure start t, every camera's image and truth.

    A generator in time order, so a long take never sits in memory. Frame i's noise is seeded
    by (seed, camera name, first + i), so a take rendered in pieces (each piece passing its
    first frame number) is the same as one rendered whole: split a long take across
    processes that way. (A process pool inside did not pay: shipping each 1 MB frame back
    through a pipe cost as much as rendering it.)
    """
    if not exposure_s > 0:
        raise SceneError(f"exposure {exposure_s} s must be positive")
    for i, t in enumerate(times, start=first):
        images, truths = [], []
        for cam in cameras:
            rng = np.random.default_rng([seed, zlib.crc32(cam.name.encode()), i])
            img, tr = render_view(cam, scene, float(t), float(t) + exposure_s, sensor, rng, blur=blur,
                                  optics=optics, seed=seed)
            images.append(img)
            truths.append(tr)
        yield float(t), images, truths


class SceneRenderer:
    """A ``hw_mocks.cameras.Renderer`` for one mock camera: the scene as that camera sees it.

    Strobe k's edge is at scene time t_origin + k x period. panel: another Renderer (the LED
    timecode panel) whose image is laid into the top-left corner, brighter pixel wins.
    """

    def __init__(self, scene: Scene, camera: CameraModel, sensor: Sensor | None = None, *, panel=None,
                 t_origin: float = 0.0, blur: bool = True, optics: Optics = Optics(), seed: int = 0):
        self.scene = scene
        self.camera = camera
        self.sensor = _sensor_for(camera, sensor)
        self.panel = panel
        self.t_origin = t_origin
        self.blur = blur
        self.optics = optics
        self.seed = seed

    def exposure_times(self, code_seq: int, start_ns: int, end_ns: int, period_ns: int) -> tuple[float, float]:
        edge = self.t_origin + code_seq * period_ns * 1e-9
        return edge + start_ns * 1e-9, edge + end_ns * 1e-9

    def __call__(self, code_seq: int, start_ns: int, end_ns: int, period_ns: int,
                 rng: np.random.Generator) -> np.ndarray:
        t0, t1 = self.exposure_times(code_seq, start_ns, end_ns, period_ns)
        img, _ = render_view(self.camera, self.scene, t0, t1, self.sensor, rng, blur=self.blur,
                             optics=self.optics, seed=self.seed)
        if self.panel is not None:
            p = self.panel(code_seq, start_ns, end_ns, period_ns, rng)
            h, w = min(p.shape[0], img.shape[0]), min(p.shape[1], img.shape[1])
            np.maximum(img[:h, :w], p[:h, :w], out=img[:h, :w])
        return img
