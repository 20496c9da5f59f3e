"""Board ↔ host clock model from ping exchanges, and counter unwrapping (array form).

A ping gives four stamps: the host sends at ``host_send_ns`` (t1), the board
receives at ``board_rx_us`` (t2) and answers at ``board_tx_us`` (t3), the host
receives at ``host_recv_ns`` (t4).  The model is linear::

    board_us ≈ board_ref_us + a + (1 + drift) · (host_us − host_ref_us)

Method.  With θ(x) = board − host, every ping bounds θ from both sides, whatever
the path delays are: ``θ(t1) ≤ t2 − t1`` (the request took ≥ 0) and
``θ(t4) ≥ t3 − t4`` (the reply took ≥ 0).  Latency spikes only loosen a bound, so
the information is in each direction's fastest pings.  The minimum-delay envelope
(the lower convex hull of the upper bounds, the linear programme of Moon, Skelly &
Towsley 1999) uses only the single fastest ping each way, and on a real link the
fastest deliveries are rare outliers that wander (a pty: 26 µs once, 58 µs at the
1st percentile), which moves the offset and above all tilts the drift.  So each
direction's envelope is its 1% regression quantile instead (the same LP with the
pinball loss; ``ENVELOPE_QUANTILE``), fitted to both directions at once with one
shared slope, the drift, and an intercept each: the slope comes from all the low
pings of both directions, and a delay floor that drifts the same way in both
directions cancels in it.  The offset at the window's mean time is the midpoint
of the two envelopes, i.e. it assumes the two directions' 1% delays are equal,
and is then kept within the hard bounds that every ping sets.  Below 100 pings a
direction's 1% quantile is its minimum: the minimum-delay LP with a shared slope.  A ping with a
huge one-sided delay sits far above its envelope and cannot move the fit; a few
impossibly fast ones move it by a few point spacings.  Pings with a negative or
implausibly small round trip (corrupt stamps) are dropped before the fit.  The
profiled loss is convex in the slope, so a golden-section search solves it
exactly, ~2 ms for 4096 pings.  The online form keeps a sliding window (time and
count bounded) and refits lazily.

The stated uncertainty is statistical, assuming the two directions have the same
low-quantile delay; ``asymmetry_bound_us`` is the hard bound without that
assumption.  No two-way method can see a difference between the directions'
delays: it biases the offset by half of it (on a pty with Python at both ends the
reply path is 10-30 µs slower, see tests/sync/test_sync_test_cli.py), while the
drift is immune to any constant asymmetry.
"""

from __future__ import annotations

import collections
import logging
import math
from dataclasses import dataclass
from typing import Iterable

import numpy as np

from .errors import SyncError

log = logging.getLogger(__name__)

__all__ = ["unwrap", "ClockFit", "fit_board_clock", "drift_sigma", "BoardClock", "pings_to_array", "as_clock",
           "ClockDriftError", "MAX_BOARD_DRIFT_PPM", "measured_drift_ppm"]

# Board drift against the host beyond which a fit is refused.  Crystals are specified at
# ±20-50 ppm and association follows a board up to ±1000 ppm off; this leaves room for a
# fit's noise on such a board, while a wrong unit (ns for µs) is off by orders of magnitude.
MAX_BOARD_DRIFT_PPM = 1500.0


class ClockDriftError(SyncError):
    """A clock runs further off than the models follow; ``ppm`` is the figure that was found."""

    def __init__(self, message: str, ppm: float):
        super().__init__(message)
        self.ppm = float(ppm)


# --------------------------------------------------------------------------- unwrap

def unwrap(values, bits: int, *, reference=None) -> np.ndarray:
    """Unwrap a counter that wraps at ``2**bits`` into a monotone-capable int64 array.

    The array form of ``firmware_proto.core.WrapExtender`` (the one streaming form, which the
    board, the board client and the online associator use) fed the readings in order: each step is the one nearest the previous reading's.

    values: (N,) integer readings (a device µs timestamp, a frame counter), in an
        order where consecutive readings differ by less than half the wrap
        (arrival order is fine; it need not be sorted).
    bits: counter width, 1..62.
    reference: optional (N,) approximate unwrapped values in the same units;
        each output is then ``values[i] + k·2**bits`` nearest to ``reference[i]``
        (use this across gaps longer than half a wrap).
    Returns (N,) int64; without a reference the first reading keeps its value.
    """
    if not 1 <= int(bits) <= 62:
        raise SyncError("unwrap: bits=%r is outside 1..62; pass the counter's width in bits" % (bits,))
    v = np.asarray(values)
    if v.ndim != 1:
        raise SyncError("unwrap: values must be 1-D, got shape %s; pass one counter stream" % (v.shape,))
    if v.size and not np.issubdtype(v.dtype, np.integer):
        if not np.all(np.isfinite(v)) or np.any(v != np.round(v)):
            raise SyncError("unwrap: values must be integer counter readings; round or drop NaN first")
    m = np.int64(1) << np.int64(bits)
    raw = np.mod(v.astype(np.int64), m)
    if reference is not None:
        ref = np.asarray(reference, dtype=np.float64)
        if ref.shape != raw.shape:
            raise SyncError("unwrap: reference shape %s differs from values %s" % (ref.shape, raw.shape))
        k = np.round((ref - raw) / float(m)).astype(np.int64)
        return raw + k * m
    if raw.size == 0:
        return raw
    half = m >> np.int64(1)
    d = np.diff(raw)
    d = np.mod(d + half, m) - half
    out = np.empty_like(raw)
    out[0] = raw[0]
    np.cumsum(d, out=out[1:])
    out[1:] += raw[0]
    return out


# --------------------------------------------------------------------------- envelope fit

def _contact(x: np.ndarray, y: np.ndarray, s: float) -> int:
    """Index of the point a line of slope s touches when raised from below (the lowest y − s·x)."""
    return int(np.argmin(y - s * x))


def envelope_line(x, y) -> tuple[float, float, float]:
    """Supporting line of the lower convex hull of (x, y) at x = mean(x).

    x, y: (N,) float.  Every point lies on or above the returned line; among such
    lines it minimises the summed vertical gap (an LP solved geometrically).
    Returns (intercept at x=0, slope, spread) where spread estimates how far the
    line sits above the true floor: the gap to the k-th lowest point over k.

    The hull's edge over the mean is found without building the hull (a Python loop over
    every point, the online associator's largest cost): a line of slope s raised from
    below touches the hull right of the mean iff s is above that edge's slope, so a
    bisection over s brackets the edge, and wrapping from its left end to the next hull
    vertex (the least slope onward) gives the edge exactly.
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    n = len(x)
    if n == 0:
        raise SyncError("envelope fit needs at least one point")
    if n == 1 or np.ptp(x) == 0:
        return float(np.min(y)), 0.0, 0.0
    xm = float(np.mean(x))
    o = np.argsort(x, kind="stable")
    xs, ys = x[o], y[o]
    dx = np.diff(xs)
    step = np.diff(ys)[dx > 0] / dx[dx > 0]
    lo, hi = float(step.min()), float(step.max())   # every hull edge's slope is within
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if not lo < mid < hi:
            break
        if xs[_contact(xs, ys, mid)] < xm:
            lo = mid
        else:
            hi = mid
    i = _contact(xs, ys, lo)        # a hull vertex left of the mean
    if xs[i] >= xm:                 # a tie at the bracket's end (all points on one line): the leftmost
        i = int(np.argmin(np.where(xs == xs[0], ys, np.inf)))
    while True:
        right = xs > xs[i]
        sl = np.full(n, np.inf)
        sl[right] = (ys[right] - ys[i]) / (xs[right] - xs[i])
        smin = float(sl.min())
        j = int(np.flatnonzero(sl <= smin)[-1])   # collinear points: the farthest, as the hull keeps
        if xs[j] >= xm:
            break
        i = j
    slope = float((ys[j] - ys[i]) / (xs[j] - xs[i]))
    icpt = float(ys[i] - slope * xs[i])
    k = int(min(10, max(1, (n - 2) // 4)))
    if n <= 2:
        return icpt, slope, 0.0
    m = min(n - 1, k + 1)
    res = np.partition(ys - (icpt + slope * xs), m)
    return icpt, slope, float(res[m] / k)


# --------------------------------------------------------------------------- the fit

@dataclass(frozen=True)
class ClockFit:
    """One board ← host clock model (immutable snapshot).

    board_us = board_ref_us + offset_us + (1 + drift) · (host_ns − host_ref_ns)/1000

    host_ref_ns, board_ref_us: integer references (the first ping) so that the
        floats stay small.
    offset_us: board − host at the reference, beyond the references' difference (µs).
    drift: board rate / host rate − 1 (dimensionless; ``drift_ppm`` in ppm).
    x_mid_us: host µs since the reference where the fit is best (window centre).
    sigma_offset_us, sigma_drift: 1-σ statistical errors at x_mid_us.
    asymmetry_bound_us: half the gap between the two envelopes: the error bound if
        the two directions' minimum delays may differ arbitrarily.
    n_pings, n_used: pings offered, pings kept after the sanity filter.
    span_s: host time covered by the pings; rtt_min_us: smallest round trip.
    """

    host_ref_ns: int
    board_ref_us: int
    offset_us: float
    drift: float
    x_mid_us: float = 0.0
    sigma_offset_us: float = math.inf
    sigma_drift: float = math.inf
    asymmetry_bound_us: float = math.inf
    n_pings: int = 0
    n_used: int = 0
    span_s: float = 0.0
    rtt_min_us: float = math.nan

    @classmethod
    def identity(cls) -> "ClockFit":
        """board µs = host ns / 1000 exactly (for data already on one clock)."""
        return cls(0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    @property
    def drift_ppm(self) -> float:
        """Board clock rate relative to the host clock, in ppm."""
        return self.drift * 1e6

    def _x_us(self, host_ns) -> np.ndarray | float:
        h = np.asarray(host_ns)
        if np.issubdtype(h.dtype, np.integer):
            x = (h.astype(np.int64) - np.int64(self.host_ref_ns)).astype(np.float64) / 1e3
        else:
            x = (h.astype(np.float64) - float(self.host_ref_ns)) / 1e3
        return x

    def host_to_board_us(self, host_ns):
        """Host monotonic ns (scalar or (N,)) -> board µs, float64 of the same shape."""
        if type(host_ns) is int:   # one frame at a time (online association): the same arithmetic, no arrays
            x = float(host_ns - self.host_ref_ns) / 1e3
            return float(self.board_ref_us) + (self.offset_us + (1.0 + self.drift) * x)
        x = self._x_us(host_ns)
        out = float(self.board_ref_us) + (self.offset_us + (1.0 + self.drift) * x)
        return float(out) if np.ndim(out) == 0 else out

    def board_to_host_ns(self, board_us):
        """Board µs (scalar or (N,)) -> host monotonic ns, float64 of the same shape."""
        b = np.asarray(board_us)
        if np.issubdtype(b.dtype, np.integer):
            y = (b.astype(np.int64) - np.int64(self.board_ref_us)).astype(np.float64)
        else:
            y = b.astype(np.float64) - float(self.board_ref_us)
        x = (y - self.offset_us) / (1.0 + self.drift)
        out = float(self.host_ref_ns) + x * 1e3
        return float(out) if np.ndim(out) == 0 else out

    def offset_at_us(self, host_ns):
        """board µs − host µs at host time host_ns (scalar or (N,))."""
        x = self._x_us(host_ns)
        out = (float(self.board_ref_us) - self.host_ref_ns / 1e3) + self.offset_us + self.drift * x
        return float(out) if np.ndim(out) == 0 else out

    def uncertainty_us(self, host_ns=None):
        """1-σ error (µs) of host_to_board at host_ns (default: the fit's centre).

        Grows linearly away from the window centre with the drift error; assumes the
        two link directions share the same minimum delay (see asymmetry_bound_us).
        """
        if host_ns is None:
            return self.sigma_offset_us
        dx = self._x_us(host_ns) - self.x_mid_us
        out = np.hypot(self.sigma_offset_us, self.sigma_drift * dx)
        return float(out) if np.ndim(out) == 0 else out


def pings_to_array(pings) -> np.ndarray:
    """Pong-like 4-tuples or an (N, 4) array -> (N, 4) int64 array.

    Columns: host_send_ns, host_recv_ns, board_rx_us, board_tx_us.
    """
    if isinstance(pings, np.ndarray):
        a = pings
    else:
        a = np.asarray([tuple(p)[:4] for p in pings]) if len(pings) else np.empty((0, 4))
    if a.ndim != 2 or a.shape[1] != 4:
        raise SyncError("pings must be (N, 4): host_send_ns, host_recv_ns, board_rx_us, board_tx_us; got shape %s"
                        % (a.shape,))
    if not np.issubdtype(a.dtype, np.integer):
        if not np.all(np.isfinite(a)):
            raise SyncError("pings contain NaN or inf; drop incomplete exchanges before fitting")
        a = np.round(a)
    return a.astype(np.int64)


# Share of each direction's pings allowed below its envelope line (module docstring).
# 1% gave the smallest drift error on recorded pty pings, with and without 1 ms of
# link jitter (0.5% and 2% gave more); under the synthetic latency model it is about
# as good as the hull.  Below 100 pings per direction it is the minimum (k = 0).
ENVELOPE_QUANTILE = 0.01


def _envelope_loss(r: np.ndarray, k: int, q: float) -> float:
    """Pinball loss of residuals r about their k-th order statistic c, its minimiser:

    Σ ρ_q(r − c) = q·(Σr − n·c) + Σ_{r<c} (c − r), with k = ⌊q·n⌋.
    """
    part = np.partition(r, k)
    c = float(part[k])
    below = k * c - float(np.sum(part[:k])) if k else 0.0
    return q * (float(np.sum(r)) - len(r) * c) + below


def _shared_slope(x1, upper, x4, lower, q: float, s0: float, width: float) -> float:
    """Slope of the two q-envelopes fitted jointly (one slope, an intercept each).

    Minimises Σ ρ_q(upper − s·x1 − c_u) + Σ ρ_q(s·x4 − lower − c_l) over s, c_u, c_l:
    a linear-programme quantile regression of both directions at once.  Profiled
    over the intercepts it is convex and piecewise linear in s, so a golden-section
    search finds it; the bracket widens until the minimum is inside.
    """
    ku = int(min(len(x1) - 1, math.floor(q * len(x1))))
    kl = int(min(len(x4) - 1, math.floor(q * len(x4))))

    def loss(s):
        return _envelope_loss(upper - s * x1, ku, q) + _envelope_loss(s * x4 - lower, kl, q)

    g = (math.sqrt(5.0) - 1.0) / 2.0
    tol = 1e-12 + 1e-9 * abs(s0)
    for _ in range(8):
        a, b = s0 - width, s0 + width
        c, d = b - g * (b - a), a + g * (b - a)
        fc, fd = loss(c), loss(d)
        while b - a > tol:
            if fc <= fd:
                b, d, fd = d, c, fc
                c = b - g * (b - a)
                fc = loss(c)
            else:
                a, c, fc = c, d, fd
                d = a + g * (b - a)
                fd = loss(d)
        s = (a + b) / 2
        if abs(s - s0) < 0.9 * width:
            return s
        s0, width = s, width * 4
    return s


def _gap_per_point(r_sorted: np.ndarray, k: int) -> float:
    """Spacing of the residuals around the k-th order statistic: about 1/(n·density)."""
    n = len(r_sorted)
    m = max(3, k)
    lo, hi = max(0, k - m), min(n - 1, k + m)
    return float(r_sorted[hi] - r_sorted[lo]) / max(hi - lo, 1)


def _fit_array(p: np.ndarray, host_ref_ns: int, board_ref_us: int, *, min_drift_span_s: float,
               max_drift_ppm: float, quantile: float = ENVELOPE_QUANTILE) -> ClockFit:
    n_in = len(p)
    if n_in == 0:
        raise SyncError("board clock fit has no pings; ping the board (TriggerBoard.ping) before mapping times")
    x1 = (p[:, 0] - host_ref_ns).astype(np.float64) / 1e3
    x4 = (p[:, 1] - host_ref_ns).astype(np.float64) / 1e3
    y2 = (p[:, 2] - board_ref_us).astype(np.float64)
    y3 = (p[:, 3] - board_ref_us).astype(np.float64)
    rtt = (x4 - x1) - (y3 - y2)
    ok = (rtt >= 0) & (x4 >= x1) & (y3 >= y2)
    if ok.sum() >= 20:
        floor = np.quantile(rtt[ok], 0.05)
        ok &= rtt >= 0.2 * floor
    if not ok.any():
        raise SyncError("all %d pings have a negative round trip; check the host clock (time.monotonic_ns) "
                        "and the board's rx/tx stamps" % n_in)
    if (~ok).any():
        log.debug("board clock: dropped %d of %d pings with impossible round trips", int((~ok).sum()), n_in)
    x1, x4, y2, y3, rtt = x1[ok], x4[ok], y2[ok], y3[ok], rtt[ok]
    n = len(x1)
    upper = y2 - x1          # θ(x1) <= upper
    lower = y3 - x4          # θ(x4) >= lower
    span_s = float(max(x4.max(), x1.max()) - min(x1.min(), x4.min())) / 1e6
    xm = float(np.mean(np.concatenate([x1, x4])))
    if n < 3 or span_s < min_drift_span_s:
        # Too short for a drift: offset from the minimum-round-trip pings, drift 0.
        best = rtt <= np.min(rtt) + 1e-9 + 0.1 * (np.median(rtt) - np.min(rtt))
        mid = (upper[best] + lower[best]) / 2 + 0.0
        xmid = (x1[best] + x4[best]) / 2
        off = float(np.mean(mid))
        drift = 0.0
        a = off - drift * float(np.mean(xmid))
        sig_a = float(np.min(rtt)) / 2
        sig_d = max_drift_ppm * 1e-6
        bound = float(np.min(rtt)) / 2
        return ClockFit(int(host_ref_ns), int(board_ref_us), a, drift, float(np.mean(xmid)), sig_a, sig_d,
                        bound, n_in, n, span_s, float(np.min(rtt)))
    u, v = x1 - xm, x4 - xm
    drift = _shared_slope(u, upper, v, lower, quantile, 0.0, max(max_drift_ppm, 1.0) * 1e-6)
    ru = np.sort(upper - drift * u)      # θ(xm) + forward delay
    rl = np.sort(drift * v - lower)      # −θ(xm) + return delay
    ku = int(min(n - 1, math.floor(quantile * n)))
    cu, cl = float(ru[ku]), float(rl[ku])
    a_c = (cu - cl) / 2                   # at x = xm: equal q-quantile delays each way
    # Every ping bounds θ(xm) hard (given the slope): within [−min rl, min ru].
    hi, lo = float(ru[0]), -float(rl[0])
    if lo <= hi:
        a_c = min(max(a_c, lo), hi)
    a = a_c - drift * xm
    # Errors (asymptotics of regression quantiles): the k-th order statistic of n has
    # σ ≈ √(k+1) point spacings, and a quantile line's slope has σ ≈ that over the
    # spread of x; the offset and the slope are the mean of the two directions'.
    gu, gl = _gap_per_point(ru, ku), _gap_per_point(rl, ku)
    sig_c = 0.5 * math.hypot(gu, gl) * math.sqrt(ku + 1)
    x_sd = max(float(np.std(np.concatenate([u, v]))), 1.0)
    sig_a = sig_c + 0.05                  # a floor, for a perfectly sharp delay floor
    sig_d = sig_c / x_sd
    bound = max(hi - a_c, a_c - lo, 0.0)
    # Refused only when beyond the limit by more than its own error (or the asymmetry bound's
    # tilt over the window): a few seconds of pings on a loaded host read a board 1000 ppm off
    # as twice that, while a wrong unit is off by orders of magnitude.
    sig_eff = max(sig_d, 2 * bound / max(span_s * 1e6, 1.0))
    if abs(drift) - 3 * sig_eff > max_drift_ppm * 1e-6:
        raise ClockDriftError("board clock drift %.1f ppm exceeds %.0f ppm; check that host_*_ns are ns and "
                              "board_*_us are µs, else the board's crystal" % (drift * 1e6, max_drift_ppm),
                              drift * 1e6)
    return ClockFit(int(host_ref_ns), int(board_ref_us), float(a), float(drift), xm, float(sig_a), float(sig_d),
                    float(bound), n_in, n, span_s, float(np.min(rtt)))


def fit_board_clock(pings, *, min_drift_span_s: float = 2.0,
                    max_drift_ppm: float = MAX_BOARD_DRIFT_PPM) -> ClockFit:
    """Fit the board ← host clock from a batch of ping exchanges.

    pings: Pong-like tuples (host_send_ns, host_recv_ns, board_rx_us, board_tx_us)
        or an (N, 4) integer array with those columns.
    min_drift_span_s: below this host time span, drift is taken as 0 (offset only).
    max_drift_ppm: a larger fitted drift means wrong units (or a broken crystal); raises
        ClockDriftError (a SyncError) with the figure.
    Returns a ClockFit referenced to the first ping.
    """
    p = pings_to_array(pings)
    if len(p) == 0:
        raise SyncError("board clock fit has no pings; ping the board (TriggerBoard.ping) before mapping times")
    return _fit_array(p, int(p[0, 0]), int(p[0, 2]), min_drift_span_s=min_drift_span_s,
                      max_drift_ppm=max_drift_ppm)


# Contiguous time blocks the drift's jackknife deletes one at a time (drift_sigma), and the
# fewest pings a block must hold for it to be used.
JACKKNIFE_BLOCKS = 10
JACKKNIFE_MIN_PER_BLOCK = 8


def drift_sigma(pings, fit: ClockFit | None = None, *, draws: int = 64, seed: int = 0,
                blocks: int = JACKKNIFE_BLOCKS) -> float:
    """Standard error (1 σ, dimensionless) of a batch fit's drift: the largest of the fit's own
    asymptotic figure, a bootstrap over the pings (``draws`` refits on pings drawn with
    replacement, seeded, so one run gives one figure) and a jackknife over ``blocks``
    contiguous stretches of time (each refit leaves one stretch out).

    The asymptotic figure assumes the density of delays at the 1% point is well resolved; on a
    loaded host a few seconds of pings do not resolve it (16 sync-test runs of 4 s on the
    simulated rig: the drift's error was 1.7 of it rms, up to 6.5), while the bootstrap reads
    the spread from the pings themselves.  Both take the delays as the same all through the
    window, and they are not: on the simulated rig the board's serving thread shares the host
    process's interpreter lock, and when the cameras start rendering, a second or two into a
    run, the host→board 1% delay steps from ~50-90 µs to 300-1000 µs while board→host moves
    by a few tens (measured against the mock's exact clock); a loaded host's reader does
    the same to the reply path on hardware.  A delay floor that changes in one direction only
    is a change of the asymmetry, which no two-way method sees, and it tilts the fit: 20 ppm
    over 12 s of pings, 2.6 times the bootstrap's figure.  Leaving out a stretch of time moves
    the fit by as much as the stretch's floor differs from the rest, so the jackknife's spread
    covers such a change (the same run: 17 ppm) and stays near the bootstrap's where the floors
    hold still.  Costs ``draws + blocks`` fits (~0.1 s for 800 pings).
    pings: as for fit_board_clock; fit: their fit (None: fitted here).
    """
    p = pings_to_array(pings)
    fit = fit_board_clock(p) if fit is None else fit
    if len(p) < 8 or not math.isfinite(fit.sigma_drift) or fit.span_s < 2.0:
        return fit.sigma_drift
    refit = lambda q: _fit_array(q, fit.host_ref_ns, fit.board_ref_us, min_drift_span_s=0.0,  # noqa: E731
                                 max_drift_ppm=MAX_BOARD_DRIFT_PPM).drift
    rng = np.random.default_rng(seed)
    d = []
    for _ in range(draws):
        try:
            d.append(refit(p[np.sort(rng.integers(0, len(p), len(p)))]))
        except SyncError:   # a draw beyond the limit: its spread is the figure's point
            continue
    sigma = max(fit.sigma_drift, float(np.std(d, ddof=1))) if len(d) >= 8 else fit.sigma_drift
    return max(sigma, _block_jackknife(p, refit, blocks))


def _block_jackknife(p: np.ndarray, refit, blocks: int) -> float:
    """Jackknife standard error of refit(pings) over contiguous blocks of send time, (N, 4) -> float;
    0 when the pings are too few for that many blocks."""
    if blocks < 2 or len(p) < blocks * JACKKNIFE_MIN_PER_BLOCK:
        return 0.0
    order = np.argsort(p[:, 0], kind="stable")
    parts = np.array_split(order, blocks)
    d = []
    for k in range(blocks):
        keep = np.sort(np.concatenate(parts[:k] + parts[k + 1:]))
        try:
            d.append(refit(p[keep]))
        except SyncError:
            return math.inf   # leaving out a stretch finds the drift beyond the limit: nothing is sure
    d = np.asarray(d)
    return float(math.sqrt((blocks - 1) / blocks * float(np.sum((d - d.mean()) ** 2))))


def as_clock(clock):
    """None -> the identity ClockFit; a ClockFit or BoardClock as it is; anything else a SyncError."""
    if clock is None:
        return ClockFit.identity()
    if not hasattr(clock, "host_to_board_us"):
        raise SyncError("clock must be a ClockFit or BoardClock (from sync.clock), got %s" % type(clock).__name__)
    return clock


def measured_drift_ppm(clock, min_span_s: float = 2.0) -> float:
    """The board's drift against the host (ppm) by a ClockFit or BoardClock; NaN while the
    pings span too little time for a drift (the fit then holds it at 0), or the fit fails."""
    try:
        fit = getattr(clock, "fit", clock)
        min_span_s = getattr(clock, "min_drift_span_s", min_span_s)
        return float(fit.drift_ppm) if fit.span_s >= min_span_s else math.nan
    except SyncError:
        return math.nan


class BoardClock:
    """Online board ← host clock: add pings as they arrive, query at any time.

    Memory is bounded by a sliding window of at most ``max_pings`` pings spanning at
    most ``window_s`` seconds of host time.  The fit is recomputed lazily on the
    first query after new pings (O(window): ~1 ms for 600 pings, ~2 ms for 4096).
    """

    def __init__(self, window_s: float = 120.0, max_pings: int = 4096, *, min_drift_span_s: float = 2.0,
                 max_drift_ppm: float = MAX_BOARD_DRIFT_PPM):
        if window_s <= 0 or max_pings < 1:
            raise SyncError("BoardClock: window_s=%r and max_pings=%r must be positive" % (window_s, max_pings))
        self.window_s = float(window_s)
        self.max_pings = int(max_pings)
        self.min_drift_span_s = min_drift_span_s
        self.max_drift_ppm = max_drift_ppm
        self._pings: collections.deque = collections.deque(maxlen=self.max_pings)
        self._ref: tuple[int, int] | None = None
        self._fit: ClockFit | None = None
        self.n_seen = 0

    def add(self, pong) -> None:
        """Add one exchange (a Pong or any 4-tuple host_send_ns, host_recv_ns, board_rx_us, board_tx_us)."""
        t = tuple(int(v) for v in tuple(pong)[:4])
        if len(t) != 4:
            raise SyncError("a ping needs 4 stamps (host_send_ns, host_recv_ns, board_rx_us, board_tx_us), got %r"
                            % (pong,))
        if self._ref is None:
            self._ref = (t[0], t[2])
        self._pings.append(t)
        self.n_seen += 1
        newest = t[1]
        limit = newest - int(self.window_s * 1e9)
        while self._pings and self._pings[0][0] < limit:
            self._pings.popleft()
        self._fit = None

    def add_many(self, pings: Iterable) -> None:
        """Add several exchanges (tuples or an (N, 4) array), oldest first."""
        for p in (pings_to_array(pings) if isinstance(pings, np.ndarray) else pings):
            self.add(p)

    def __len__(self) -> int:
        return len(self._pings)

    @property
    def ready(self) -> bool:
        """True once there is at least one usable ping."""
        return len(self._pings) > 0

    @property
    def fit(self) -> ClockFit:
        """The current model (a frozen ClockFit); raises SyncError with no pings."""
        if self._fit is None:
            if not self._pings:
                raise SyncError("board clock has no pings yet; call add() with ping exchanges before mapping times")
            p = np.asarray(self._pings, dtype=np.int64)
            self._fit = _fit_array(p, self._ref[0], self._ref[1], min_drift_span_s=self.min_drift_span_s,
                                   max_drift_ppm=self.max_drift_ppm)
        return self._fit

    # Delegates, so that a BoardClock can stand wherever a ClockFit is expected.
    def host_to_board_us(self, host_ns):
        """Host monotonic ns -> board µs (scalar or array), with the current fit."""
        return self.fit.host_to_board_us(host_ns)

    def board_to_host_ns(self, board_us):
        """Board µs -> host monotonic ns (scalar or array), with the current fit."""
        return self.fit.board_to_host_ns(board_us)

    def offset_at_us(self, host_ns):
        """board µs − host µs at host_ns, with the current fit."""
        return self.fit.offset_at_us(host_ns)

    def uncertainty_us(self, host_ns=None):
        """1-σ µs error of host_to_board at host_ns (default: the window centre)."""
        return self.fit.uncertainty_us(host_ns)

    @property
    def drift_ppm(self) -> float:
        """Current board drift relative to the host, ppm."""
        return self.fit.drift_ppm
