"""Marker spots as an image sensor records them: the core of the mock cameras' renderer.

``SpotRenderer(sensor).render(paths, flux, sigma, rng)`` returns one (H, W) uint8 frame.

Image model, per pixel: black level + read noise + signal + shot noise, rounded and clipped
to the sensor's full scale (so bright spots saturate into flat tops, as real ones do).
Each spot is a Gaussian point-spread function integrated over the pixel's area (differences of
the normal CDF, separable in x and y) and averaged over the positions the spot passes through
during the exposure (motion blur): ``paths[n, s]`` is spot n's centre at S instants spread
evenly over the exposure. ``flux[n]`` is the spot's total signal in DN, ``sigma[n]`` its PSF
width in pixels. Pixel (0, 0) is the centre of the top-left pixel (host_sdk.geometry.camera).

Speed: drawing 1M fresh normals per frame would be most of a mock camera's time, so the
read noise comes from a bank drawn once per sensor shape (a few frames of normals); each frame
copies a contiguous slice of it at a random offset, which shifts the pattern by a random
number of pixels: noise stays independent between pixels and does not repeat in practice.
Only the pixels under spots are computed in floating point, with fresh shot noise.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

__all__ = ["Sensor", "SpotRenderer", "blur_steps"]


@dataclass(frozen=True)
class Sensor:
    """A grayscale global-shutter sensor. Values in DN (digital numbers) of the 8-bit output."""

    width: int = 1280
    height: int = 800
    black_dn: float = 6.0  # dark level with no light
    read_noise_dn: float = 1.2  # Gaussian, per pixel per frame
    gain_dn_per_e: float = 0.04  # shot noise: variance (DN²) = signal (DN) x this
    full_scale: int = 255

    # The one noise model of the mock sensors (scene spots, the LED panel, calibration boards).
    def shot_sd(self, signal_dn):
        """Shot noise SD (DN) at signal_dn (the light's DN, any shape): variance = signal x gain."""
        return np.sqrt(self.gain_dn_per_e * np.maximum(signal_dn, 0))

    def noise_sd(self, signal_dn):
        """Read and shot noise together, SD (DN) per pixel at signal_dn."""
        return np.sqrt(self.read_noise_dn ** 2 + self.gain_dn_per_e * np.maximum(signal_dn, 0))

    def to_dn(self, values) -> np.ndarray:
        """Analog values (DN, noise included) -> the 8-bit output: rounded, clipped to 0..full_scale."""
        return np.clip(np.rint(values), 0, self.full_scale).astype(np.uint8)


_BANK_FRAMES = 3


@functools.lru_cache(maxsize=4)
def _noise_bank(sensor: Sensor, seed: int):
    """(float32 background, uint8 background) flat banks of _BANK_FRAMES + 1 frames, read-only."""
    n = sensor.width * sensor.height * (_BANK_FRAMES + 1)
    bg = np.random.default_rng(seed).standard_normal(n, dtype=np.float32)
    bg *= np.float32(sensor.read_noise_dn)
    bg += np.float32(sensor.black_dn)
    u8 = sensor.to_dn(bg)
    bg.setflags(write=False)
    u8.setflags(write=False)
    return bg, u8


def blur_steps(travel_px: float, sigma: float) -> int:
    """How many instants S to sample a path of travel_px so that the sum looks continuous (spacing ≤ σ/4)."""
    return int(max(1, np.ceil(4 * travel_px / max(sigma, 0.3)) + 1))


class SpotRenderer:
    """Renders frames of one sensor; cheap to keep one per camera (the noise bank is shared)."""

    def __init__(self, sensor: Sensor = Sensor(), noise_seed: int = 0):
        self.sensor = sensor
        self._bg, self._bg8 = _noise_bank(sensor, noise_seed)

    def background(self, rng: np.random.Generator) -> tuple[np.ndarray, int]:
        """A fresh noisy dark frame (H, W) uint8 and the bank offset it came from."""
        s = self.sensor
        n = s.width * s.height
        o = int(rng.integers(0, n * _BANK_FRAMES))
        return self._bg8[o:o + n].reshape(s.height, s.width).copy(), o

    def render(self, paths: np.ndarray, flux: np.ndarray, sigma: np.ndarray | float,
               rng: np.random.Generator) -> np.ndarray:
        """(N, S, 2) px, (N,) DN, (N,) or scalar px -> (H, W) uint8 frame.

        Spots whose path holds a NaN are not drawn (not visible to this camera).
        """
        img, offset = self.background(rng)
        self.add_spots(img, offset, paths, flux, sigma, rng)
        return img

    def spot_signal(self, paths: np.ndarray, flux: np.ndarray, sigma: np.ndarray | float
                    ) -> tuple[np.ndarray, np.ndarray]:
        """(N, S, 2), (N,), (N,) -> (flat pixel indices (M,), signal DN (M,)) of every spot, overlaps summed."""
        s = self.sensor
        paths = np.asarray(paths, float)
        if paths.ndim == 2:
            paths = paths[:, None, :]
        flux = np.broadcast_to(np.asarray(flux, float), paths.shape[:1])
        sigma = np.broadcast_to(np.asarray(sigma, float), paths.shape[:1])
        ok = np.all(np.isfinite(paths), axis=(1, 2)) & (flux > 0) & np.isfinite(sigma) & (sigma > 0)
        paths, flux, sigma = paths[ok], flux[ok], sigma[ok]
        if not len(paths):
            return np.zeros(0, np.int64), np.zeros(0)
        r = np.ceil(4 * sigma + 1)
        lo = np.floor(paths.min(axis=1) - r[:, None]).astype(int)  # (N, 2) patch corner (x, y)
        hi = np.ceil(paths.max(axis=1) + r[:, None]).astype(int)
        # Drop spots wholly off the sensor; a common patch size keeps the maths vectorised.
        on = (hi[:, 0] >= 0) & (hi[:, 1] >= 0) & (lo[:, 0] < s.width) & (lo[:, 1] < s.height)
        paths, flux, sigma, lo, hi = paths[on], flux[on], sigma[on], lo[on], hi[on]
        if not len(paths):
            return np.zeros(0, np.int64), np.zeros(0)
        pw, ph = (hi - lo).max(axis=0) + 1
        S = paths.shape[1]
        ix = lo[:, None, 0] + np.arange(pw)  # (N, pw) pixel columns
        iy = lo[:, None, 1] + np.arange(ph)
        inv = (1.0 / sigma)[:, None, None]
        dx = (ix[:, None, :] - paths[:, :, 0:1]) * inv  # (N, S, pw)
        dy = (iy[:, None, :] - paths[:, :, 1:2]) * inv
        half = 0.5 * inv
        gx = ndtr(dx + half) - ndtr(dx - half)
        gy = ndtr(dy + half) - ndtr(dy - half)
        patch = np.einsum("nsi,nsj->nji", gx, gy) * (flux / S)[:, None, None]  # (N, ph, pw)
        X = np.broadcast_to(ix[:, None, :], patch.shape)
        Y = np.broadcast_to(iy[:, :, None], patch.shape)
        inside = (X >= 0) & (X < s.width) & (Y >= 0) & (Y < s.height) & (patch > 1e-3)
        flat = (Y[inside] * s.width + X[inside]).astype(np.int64)
        idx, inv_idx = np.unique(flat, return_inverse=True)
        return idx, np.bincount(inv_idx, weights=patch[inside], minlength=len(idx))

    def add_spots(self, img: np.ndarray, offset: int, paths: np.ndarray, flux: np.ndarray,
                  sigma: np.ndarray | float, rng: np.random.Generator) -> None:
        """Adds spots to img (from background(), bank offset) in place: signal, shot noise, saturation."""
        s = self.sensor
        idx, sig = self.spot_signal(paths, flux, sigma)
        if not len(idx):
            return
        shot = rng.standard_normal(len(idx)) * s.shot_sd(sig)
        img.reshape(-1)[idx] = s.to_dn(self._bg[offset + idx] + sig + shot)
