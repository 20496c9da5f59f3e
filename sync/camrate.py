"""A camera's device clock rate against the board's, estimated from its stamps alone.

A triggered camera's stamps sit on a lattice whose step is one strobe period times the
device/board rate ratio; the step is estimated from the intervals themselves and refined
by least squares on the integer lattice indices, so a clock far off the board's is
measured as well as a true one.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["line_fit", "slope_sigma", "stamp_quantum_us", "lattice_step", "lattice_rate"]


def line_fit(x: np.ndarray, y: np.ndarray, r_prior: float | None = None, min_span: float = 0.0):
    """y ≈ c + r·x by least squares, (n,), (n,) -> (c, r); with too small an x span, r stays r_prior."""
    xm, ym = float(np.mean(x)), float(np.mean(y))
    dx = x - xm
    sxx = float(np.dot(dx, dx))
    if r_prior is not None and (len(x) < 3 or np.ptp(x) < min_span):
        r = r_prior
    else:
        r = float(np.dot(dx, y - ym) / sxx) if sxx > 0 else (1.0 if r_prior is None else r_prior)
    return ym - r * xm, r


def slope_sigma(x: np.ndarray, y: np.ndarray, c: float, r: float, quantum: float = 0.0) -> float:
    """Standard error (1 σ) of the slope r of y ≈ c + r·x, (n,), (n,) -> float; NaN below 3 points.

    The least-squares figure √(Σe²/(n−2) / Σ(x−x̄)²) treats the residuals as independent; a
    stamp's rounding is not: when the strobe period is no whole number of stamp units, the
    rounding error of successive stamps walks slowly (a vernier), a ramp of up to one unit
    across the window, which tilts the slope by up to quantum/span.  That tilt, taken as
    uniform within its bound (σ = quantum/(√3·span)), is added in quadrature.
    quantum: the stamps' combined resolution in y units (``stamp_quantum_us``).
    """
    n = len(x)
    if n < 3:
        return math.nan
    dx = x - float(np.mean(x))
    sxx = float(np.dot(dx, dx))
    if sxx <= 0:
        return math.nan
    e = y - (c + r * x)
    return math.hypot(math.sqrt(float(np.dot(e, e)) / (n - 2) / sxx), quantum / (math.sqrt(3) * float(np.ptp(x))))


def stamp_quantum_us(device_ticks_per_us: float) -> float:
    """Combined resolution (µs) of a (device stamp, strobe time) pair: the board's µs and the device's tick."""
    return math.hypot(1.0, 1.0 / device_ticks_per_us)


def lattice_rate(t: np.ndarray, period_us: float, tol_us: float) -> float:
    """Device clock rate against the board's − 1, from a camera's stamps t (m,) device µs (any order).

    The step per strobe is fitted by least squares over the whole lattice (a median of
    intervals only resolves the stamps' µs, 240 ppm at 240 Hz); NaN when the stamps do
    not sit on a lattice near the strobe period.
    """
    ts = np.sort(np.asarray(t, dtype=np.float64))
    if len(ts) < 4:
        return math.nan
    step = lattice_step(np.diff(ts), period_us, tol_us, 0.5 * (len(ts) - 1))
    if step is None:
        return math.nan
    n = np.rint((ts - ts[0]) / step)
    on = np.abs(ts - ts[0] - n * step) <= tol_us / 2
    _, r = line_fit(n[on], ts[on])
    return r / period_us - 1


def lattice_step(d: np.ndarray, P: float, tol: float, need: float) -> float | None:
    """The device clock's step per strobe, estimated from the intervals d (device µs) themselves.

    d: (m−1,) intervals between consecutive stamps.  Whole strobe counts come from the
    board's period P (right while the rate error stays under 1/128: a gap of up to 64
    strobes rounds true); the step is then their median per-strobe interval, so a
    clock hundreds of ppm off the board's locks as well as a true one.  None when fewer
    than `need` (and 3) intervals sit on that step within tol/2.
    """
    k = np.rint(d / P)
    cand = (k >= 1) & (k <= 64)
    if cand.sum() < 3:
        return None
    step = float(np.median(d[cand] / k[cand]))
    k = np.rint(d / step)
    ok = (k >= 1) & (k <= 64) & (np.abs(d - k * step) <= tol / 2)
    if ok.sum() < max(3, need):
        return None
    return float(np.median(d[ok] / k[ok]))
