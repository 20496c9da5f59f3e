"""Where the LED timecode panel's LEDs are in an image, and how bright each one is.

The panel (``firmware_proto.timecode``) appears in the image (or image region) as a row of
``N_LEDS`` square spots on a dark background, blurred by the optics. ``PixelLayout`` says
where; ``spot_images`` gives each LED's image at unit level; ``measure`` inverts the image
model ``image = background + sum_j level_j * spot_j + noise`` by least squares, so light
that blur spills into a neighbour's pixels is given back to the LED it came from.

Units: pixels for geometry (pixel (r, c) covers [c, c+1) x [r, r+1)), DN for levels.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

from firmware_proto import timecode as TC

from .errors import SyncError

__all__ = ["PixelLayout", "spot_images", "LedLevels", "measure", "measure_batch"]


@dataclass(frozen=True)
class PixelLayout:
    """The panel in an image: an axis-aligned row of square LED spots.

    width, height: image size in px. x0, y0: centre of LED 0's spot in px (LED j's centre is
    x0 + j * pitch). pitch: centre-to-centre spacing, px. spot: side of a spot, px.
    blur_px: standard deviation of the optics' Gaussian blur, px (0 = sharp).
    The default fills a 160 x 24 image: 19 spots of 6 x 6 px, 2 px apart.
    """

    width: int = 160
    height: int = 24
    x0: float = 8.0
    y0: float = 12.0
    pitch: float = 8.0
    spot: float = 6.0
    blur_px: float = 0.6
    n_leds: int = TC.N_LEDS

    def __post_init__(self) -> None:
        half = self.spot / 2
        last = self.x0 + (self.n_leds - 1) * self.pitch
        if self.spot <= 0 or self.pitch < self.spot or self.blur_px < 0:
            raise SyncError(f"panel layout: spot {self.spot} px, pitch {self.pitch} px, blur {self.blur_px} px "
                            "need spot > 0, pitch >= spot and blur >= 0")
        if self.x0 - half < 0 or last + half > self.width or self.y0 - half < 0 or self.y0 + half > self.height:
            raise SyncError(f"panel layout: spots span x {self.x0 - half:g}..{last + half:g}, "
                            f"y {self.y0 - half:g}..{self.y0 + half:g} px, outside the "
                            f"{self.width} x {self.height} image; move x0/y0 or enlarge the image")

    def centres(self) -> np.ndarray:
        """(N, 2) spot centres (x, y) in px."""
        j = np.arange(self.n_leds, dtype=float)
        return np.stack([self.x0 + j * self.pitch, np.full_like(j, self.y0)], axis=1)


def _pixel_profile(n: int, centre: float, side: float, blur: float) -> np.ndarray:
    """(n,) fraction of each pixel covered by a box [centre ± side/2] blurred by N(0, blur²)."""
    edges = np.arange(n + 1, dtype=float)
    lo, hi = centre - side / 2, centre + side / 2
    if blur == 0:
        return np.clip(np.minimum(edges[1:], hi) - np.maximum(edges[:-1], lo), 0, None)

    # ∫ over the pixel of Φ((x - e)/σ) dx, from the antiderivative σ(uΦ(u) + φ(u)).
    def prim(x, e):
        u = (x - e) / blur
        return blur * (u * ndtr(u) + np.exp(-0.5 * u * u) / np.sqrt(2 * np.pi))

    cum = prim(edges, lo) - prim(edges, hi)
    return np.diff(cum)


@functools.lru_cache(maxsize=16)
def spot_images(layout: PixelLayout) -> np.ndarray:
    """(N, H, W) float64: each LED's image at level 1 (a spot pixel far from its edges reads 1)."""
    cx = layout.centres()[:, 0]
    fy = _pixel_profile(layout.height, layout.y0, layout.spot, layout.blur_px)
    out = np.empty((layout.n_leds, layout.height, layout.width))
    for j in range(layout.n_leds):
        out[j] = fy[:, None] * _pixel_profile(layout.width, cx[j], layout.spot, layout.blur_px)[None, :]
    out.setflags(write=False)
    return out


@functools.lru_cache(maxsize=16)
def _unmixer(layout: PixelLayout) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(design (P, N+1), pseudo-inverse (N+1, P), per-level noise gain (N+1,))."""
    spots = spot_images(layout).reshape(layout.n_leds, -1).T
    design = np.hstack([spots, np.ones((spots.shape[0], 1))])
    pinv = np.linalg.pinv(design)
    gain = np.sqrt(np.sum(pinv * pinv, axis=1))  # level sigma per unit pixel sigma
    for a in (design, pinv, gain):
        a.setflags(write=False)
    return design, pinv, gain


@dataclass(frozen=True)
class LedLevels:
    """One image reduced to LED brightness.

    levels: (N,) DN above the image background, per LED (an LED lit through the whole
    exposure reads its full scale). sigma: (N,) their standard deviations, DN, from the
    pixel noise seen in the fit residual. background_dn: the image's black level.
    pixel_sigma_dn: that noise per pixel.
    """

    levels: np.ndarray
    sigma: np.ndarray
    background_dn: float
    pixel_sigma_dn: float


def _check_shape(imgs: np.ndarray, layout: PixelLayout) -> np.ndarray:
    if imgs.shape[1:] != (layout.height, layout.width):
        shape = imgs.shape[1:]
        raise SyncError(f"timecode image is {shape[1] if len(shape) > 1 else '?'} x {shape[0] if shape else '?'} px "
                        f"but the panel layout is {layout.width} x {layout.height}; crop the panel region "
                        "or pass its PixelLayout")
    return imgs


def measure(image: np.ndarray, layout: PixelLayout = PixelLayout()) -> LedLevels:
    """(H, W) image (any numeric dtype) -> LedLevels by least squares on the spot model."""
    return measure_batch(np.asarray(image)[None], layout)[0]


def measure_batch(images: np.ndarray, layout: PixelLayout = PixelLayout()) -> list[LedLevels]:
    """(F, H, W) images -> F LedLevels, all in one product."""
    imgs = _check_shape(np.asarray(images), layout)
    theta, sigma, gain = _levels(imgs, layout)
    return [LedLevels(theta[f, :-1], gain[:-1] * sigma[f], float(theta[f, -1]), float(sigma[f]))
            for f in range(len(imgs))]


def levels_batch(images: np.ndarray, layout: PixelLayout = PixelLayout()) -> tuple[np.ndarray, np.ndarray]:
    """(F, H, W) images -> (levels (F, N) DN above background, sigma (F, N) DN), as arrays."""
    imgs = _check_shape(np.asarray(images), layout)
    theta, sigma, gain = _levels(imgs, layout)
    return theta[:, :-1], sigma[:, None] * gain[None, :-1]


def _levels(imgs: np.ndarray, layout: PixelLayout) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    design, pinv, gain = _unmixer(layout)
    pix = imgs.reshape(len(imgs), -1).astype(float)
    if len(pix) < 32:
        # einsum, not BLAS: for a few images BLAS's thread start-up dominates.
        theta = np.einsum("ij,fj->fi", pinv, pix)
        resid = pix - np.einsum("ij,fj->fi", design, theta)
        rss = np.einsum("fp,fp->f", resid, resid)
    else:
        # Many images: the residual's sum of squares without forming the residual,
        # ||p||² − θ·(Dᵀp), exact for the least-squares θ and 10x cheaper.
        theta = pix @ pinv.T
        rss = np.einsum("fp,fp->f", pix, pix) - np.einsum("fi,fi->f", theta, pix @ design)
    dof = max(pix.shape[1] - theta.shape[1], 1)
    # uint8 rounding alone leaves 1/sqrt(12) DN; never claim less.
    sigma = np.maximum(np.sqrt(np.maximum(rss, 0.0) / dof), 0.29)
    return theta, sigma, gain
