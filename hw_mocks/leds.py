"""The LED timecode panel as a mock camera sees it.

``PanelRenderer(layout)(seq, start_ns, end_ns, period_ns, rng)`` returns the (H, W) uint8
image of the panel (``firmware_proto.timecode``) integrated over the exposure window
[start_ns, end_ns] relative to strobe ``seq``'s edge: the window may start before the edge
(negative trigger delay) and run past the next edges; each LED's light is its lit time
inside the window, summed analytically over the periods the window touches, each period
showing its own strobe's code. The signature is ``hw_mocks.cameras.Renderer``.

Image model: black level + Σ_j level_j · spot_j (``sync.panel.spot_images``: square spots,
Gaussian blur) + Gaussian read noise (and optional shot noise), rounded and clipped to uint8.
Read noise comes, by default, from a bank of unit normals drawn once: each image adds two
slices of it at offsets from the caller's rng, scaled by 1/√2 (Gaussian, independent between
pixels, not repeating in practice), because drawing 4000 fresh normals per image would be most
of the render time of a mock camera thread; ``exact_noise=True`` draws them fresh.
level_j = full_scale_dn · lit_j / exposure, so an LED lit through the whole exposure reads
full scale whatever the exposure (a camera whose gain was set on the panel); pass
``dn_per_us`` instead for a fixed light per µs.
"""

from __future__ import annotations

import functools

import numpy as np

from firmware_proto import timecode as TC
from sync.panel import PixelLayout, spot_images

from .render import Sensor

__all__ = ["PanelRenderer", "lit_times_ns"]

_PHASE = np.arange(TC.PHASE0, TC.CODE0)
_CODE = np.arange(TC.CODE0, TC.PARITY)
_BANK = 16  # unit-normal noise frames drawn once per renderer


@functools.lru_cache(maxsize=32)
def _phase_intervals(period_ns: int, sys_hz: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every phase LED's on-intervals in one period: (starts, ends, LED index), ns."""
    starts, ends, leds = [], [], []
    for led in _PHASE:
        for a, b in TC.on_intervals(int(led), 0, period_ns, sys_hz):
            starts.append(a)
            ends.append(b)
            leds.append(led)
    out = (np.array(starts, float), np.array(ends, float), np.array(leds))
    for a in out:
        a.setflags(write=False)
    return out


def lit_times_ns(seq: int, start_ns: float, end_ns: float, period_ns: int, *, sys_hz: int = TC.DEFAULT_SYS_HZ,
                 dark_before_run: bool = True) -> np.ndarray:
    """(N,) ns each LED is lit inside [start_ns, end_ns] (relative to strobe seq's edge).

    dark_before_run: the panel is off before strobe 0 (periods of negative sequence number).
    """
    T = float(period_ns)
    a, b = float(start_ns), float(end_ns)
    out = np.zeros(TC.N_LEDS)
    if not b > a:
        return out
    starts, ends, leds = _phase_intervals(int(period_ns), int(sys_hz))
    for p in range(int(np.floor(a / T)), int(np.ceil(b / T))):
        k = seq + p
        if k < 0 and dark_before_run:
            continue
        lo, hi = max(a, p * T), min(b, (p + 1) * T)
        if hi <= lo:
            continue
        whole = hi - lo
        ov = np.clip(np.minimum(ends + p * T, hi) - np.maximum(starts + p * T, lo), 0, None)
        out += np.bincount(leds, weights=ov, minlength=TC.N_LEDS)
        out[TC.REF_ON] += whole
        code = TC.code_bits(k)
        out[_CODE] += whole * ((code >> np.arange(TC.CODE_BITS)) & 1)
        out[TC.PARITY] += whole * TC.parity_bit(k)
    return out


class PanelRenderer:
    """Renders the panel for a mock camera (a ``hw_mocks.cameras.Renderer``).

    layout: where the panel sits in the image. full_scale_dn: level of an LED lit through the
    whole exposure, above black (ignored when dn_per_us is given). black_dn: sensor black
    level. noise_dn: read noise sigma per pixel. electrons_per_dn: shot noise (None: off).
    gains: (N,) per-LED brightness mismatch (default all 1). sys_hz: board clock.
    """

    def __init__(self, layout: PixelLayout = PixelLayout(), *, full_scale_dn: float = 200.0,
                 dn_per_us: float | None = None, black_dn: float = 16.0, noise_dn: float = 2.0,
                 electrons_per_dn: float | None = None, gains=None, sys_hz: int = TC.DEFAULT_SYS_HZ,
                 exact_noise: bool = False) -> None:
        self.layout = layout
        self.full_scale_dn = float(full_scale_dn)
        self.dn_per_us = None if dn_per_us is None else float(dn_per_us)
        self.black_dn = float(black_dn)
        self.noise_dn = float(noise_dn)
        self.electrons_per_dn = electrons_per_dn
        # the mock sensors' one noise model (hw_mocks.render.Sensor), with this panel's levels
        self.sensor = Sensor(layout.width, layout.height, self.black_dn, self.noise_dn,
                             1.0 / electrons_per_dn if electrons_per_dn else 0.0)
        self.gains = np.ones(TC.N_LEDS) if gains is None else np.asarray(gains, dtype=float)
        if self.gains.shape != (TC.N_LEDS,):
            raise ValueError(f"gains must have {TC.N_LEDS} entries, got {self.gains.shape}")
        self.sys_hz = int(sys_hz)
        self._spots = spot_images(layout).reshape(TC.N_LEDS, -1)
        self.exact_noise = exact_noise
        n = self._spots.shape[1]
        bank = np.random.default_rng(0x1ED5).standard_normal((_BANK, n))
        self._bank = np.concatenate([bank, bank], axis=1)  # any slice of n is a view

    def levels(self, seq: int, start_ns: float, end_ns: float, period_ns: int) -> np.ndarray:
        """(N,) noiseless LED levels in DN above black."""
        lit = lit_times_ns(seq, start_ns, end_ns, period_ns, sys_hz=self.sys_hz)
        if self.dn_per_us is not None:
            scale = self.dn_per_us / 1e3
        else:
            scale = self.full_scale_dn / max(float(end_ns) - float(start_ns), 1e-9)
        return lit * scale * self.gains

    def render(self, seq: int, start_ns: float, end_ns: float, period_ns: int,
               rng: np.random.Generator) -> np.ndarray:
        """(H, W) uint8 image of the panel for one exposure."""
        # einsum, not BLAS: for this small product BLAS's thread start-up dominates.
        signal = np.einsum("j,jp->p", self.levels(seq, start_ns, end_ns, period_ns), self._spots)
        n = signal.shape[0]
        if self.exact_noise:
            noise = rng.standard_normal(n) * self.noise_dn
        else:
            i, j, a, b = rng.integers(0, (_BANK, _BANK, n, n))
            noise = (self._bank[i, a:a + n] + self._bank[j, b:b + n]) * (self.noise_dn / np.sqrt(2))
        if self.electrons_per_dn:
            noise += rng.standard_normal(signal.shape) * self.sensor.shot_sd(signal)
        return self.sensor.to_dn(signal + noise + self.black_dn).reshape(self.layout.height, self.layout.width)

    __call__ = render
