"""Board ← host clock model and counter unwrapping, on synthetic ping exchanges."""

import logging

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_proto.core import WrapExtender
from synth import ping_stamps
from sync.clock import BoardClock, ClockFit, envelope_line, fit_board_clock, unwrap
from sync.errors import SyncError

log = logging.getLogger(__name__)


def _session(rng, duration_s=60.0, hz=10.0, drift=None):
    eps = rng.uniform(-100e-6, 100e-6) if drift is None else drift
    boff = rng.uniform(1e9, 1e11)
    hoff = int(rng.integers(10**12, 10**15))
    tau = np.sort(rng.uniform(0, duration_s * 1e6, int(duration_s * hz)))
    return ping_stamps(rng, tau, boff, eps, hoff), eps, boff, hoff


def _true_offset(h_ns, eps, boff, hoff):
    return boff + eps * (np.asarray(h_ns, dtype=np.float64) - hoff) / 1e3 - hoff / 1e3


# --------------------------------------------------------------------------- unwrap

def test_unwrap_crosses_32bit_wraps_in_any_order():
    rng = np.random.default_rng(1)
    true = np.int64(2**32 - 5_000_000) + np.cumsum(rng.integers(1, 1_000_000, 20_000)).astype(np.int64)
    assert true[-1] > 2**33          # two wraps
    jiggle = true.copy()
    for i in range(0, len(jiggle) - 1, 7):  # out of order by one
        jiggle[i], jiggle[i + 1] = jiggle[i + 1], jiggle[i]
    out = unwrap(jiggle % 2**32, 32)
    assert np.array_equal(out, jiggle)


@settings(max_examples=60, deadline=None)
@given(bits=st.integers(4, 40), start=st.integers(0, 2**40), steps=st.lists(st.integers(-50, 400), min_size=1,
                                                                           max_size=200))
def test_unwrap_property(bits, start, steps):
    m = 2**bits
    half = m // 2
    steps = [s % half if abs(s) >= half else s for s in steps]   # consecutive differences below half a wrap
    true = start % m + np.cumsum([0] + steps)
    out = unwrap(true % m, bits)
    assert np.array_equal(out, true)
    # the streaming form gives the same values wherever time never runs back past its first epoch
    if true.min() >= 0:
        un = WrapExtender(bits)
        assert [un.extend(int(v)) for v in (true % m)] == list(true)


@settings(max_examples=100, deadline=None)
@given(bits=st.integers(4, 32), start=st.integers(0, 2**40), data=st.data())
def test_unwrap_is_the_array_form_of_the_firmwares_wrap_extender(bits, start, data):
    # Readings in arrival order: time moves on by under a quarter wrap, a late one is under a
    # quarter wrap old (the frames of a camera, reordered in transport): both forms agree, and
    # are right (a late reading is not older than the first, as the firmware's extender requires).
    q = max(1, 2**bits // 4 - 1)
    steps = data.draw(st.lists(st.tuples(st.integers(0, q), st.integers(0, q)), max_size=200))
    true, t = [start % 2**bits], start % 2**bits
    for step, lag in steps:
        t += step
        true.append(t)
        if lag and t - lag >= start % 2**bits:
            true.append(t - lag)
    true = np.array(true, dtype=np.int64)
    ext = WrapExtender(bits)
    assert [ext.extend(v) for v in (true % 2**bits).tolist()] == true.tolist()
    assert np.array_equal(unwrap(true % 2**bits, bits), true)


def test_unwrap_with_reference_spans_long_gaps():
    true = np.array([10, 2**32 * 3 + 17, 2**32 * 7 + 5], dtype=np.int64)
    ref = true + np.array([1e6, -2e6, 5e5])
    assert np.array_equal(unwrap(true % 2**32, 32, reference=ref), true)


def test_unwrap_rejects_bad_input():
    with pytest.raises(SyncError, match="bits"):
        unwrap([1, 2], 0)
    with pytest.raises(SyncError, match="integer"):
        unwrap([1.5, np.nan], 32)
    assert unwrap([], 16).size == 0


# --------------------------------------------------------------------------- batch fit

def test_offset_p99_and_drift_under_latency_model():
    """50–200 µs one-sided latency each way, plus up to 1 ms on a random direction, ±100 ppm, 10 Hz × 60 s."""
    rng = np.random.default_rng(7)
    errs, z, derr = [], [], []
    for _ in range(150):
        p, eps, boff, hoff = _session(rng)
        fit = fit_board_clock(p)
        h = hoff + np.linspace(0, 60e9, 61).astype(np.int64)
        e = np.abs(fit.offset_at_us(h) - _true_offset(h, eps, boff, hoff))
        errs.append(e)
        z.append(e / fit.uncertainty_us(h))
        derr.append(abs(fit.drift - eps) * 1e6)
    e = np.concatenate(errs)
    p99 = float(np.percentile(e, 99))
    log.info("board clock offset error p99 %.2f µs, max %.2f µs; drift error p99 %.3f ppm", p99, e.max(),
             np.percentile(derr, 99))
    assert p99 <= 10.0
    assert np.percentile(derr, 99) <= 0.5
    # the stated uncertainty is honest: 3σ covers ≥ 97% of the errors
    assert np.mean(np.concatenate(z) < 3) >= 0.97


def test_latency_spikes_do_not_move_the_fit():
    rng = np.random.default_rng(3)
    p, eps, boff, hoff = _session(rng)
    base = fit_board_clock(p)
    spiked = p.copy()
    sel = rng.choice(len(p), 8, replace=False)
    for j, i in enumerate(sel):
        extra = int(rng.uniform(5e6, 80e6))           # 5–80 ms one way, in ns
        if j % 2:
            spiked[i, 1] += extra                      # reply held up
        else:
            spiked[i, 1] += extra                      # request held up: board stamps later too
            spiked[i, 2] += extra // 1000
            spiked[i, 3] += extra // 1000
    fit = fit_board_clock(spiked)
    h = hoff + np.linspace(0, 60e9, 13).astype(np.int64)
    assert np.max(np.abs(fit.offset_at_us(h) - base.offset_at_us(h))) <= 1.0
    assert abs(fit.drift - base.drift) * 1e6 <= 0.05
    assert np.max(np.abs(fit.offset_at_us(h) - _true_offset(h, eps, boff, hoff))) <= 10.0


def test_rare_fast_pings_do_not_tilt_the_fit():
    """A few deliveries far faster than the rest (a real link's outliers) barely move the fit.

    The minimum-delay hull follows them: 45 µs under the 50 µs floor moved it by up to 24 µs
    and 0.45 ppm in these sessions; the 1% envelopes move by a point spacing or two.
    """
    for seed in range(10):
        rng = np.random.default_rng(100 + seed)
        p, eps, boff, hoff = _session(rng)
        fast = p.copy()
        sel = rng.choice(len(p), 4, replace=False)
        fast[sel[:2], 2:] -= 45              # two requests 45 µs faster (board stamps earlier)
        fast[sel[2:], 1] -= 45_000           # two replies 45 µs faster
        base, fit = fit_board_clock(p), fit_board_clock(fast)
        h = hoff + np.linspace(0, 60e9, 13).astype(np.int64)
        assert np.max(np.abs(fit.offset_at_us(h) - base.offset_at_us(h))) <= 5.0
        assert abs(fit.drift - base.drift) * 1e6 <= 0.15
        assert np.max(np.abs(fit.offset_at_us(h) - _true_offset(h, eps, boff, hoff))) <= 10.0


def test_corrupt_pings_are_dropped():
    rng = np.random.default_rng(4)
    p, eps, boff, hoff = _session(rng)
    bad = p.copy()
    bad[5, 1] = bad[5, 0] - 1000        # received before sent
    bad[9, 3] = bad[9, 2] - 50          # board answered before it heard
    fit = fit_board_clock(bad)
    assert fit.n_used == len(p) - 2
    h = hoff + np.linspace(0, 60e9, 13).astype(np.int64)
    assert np.max(np.abs(fit.offset_at_us(h) - _true_offset(h, eps, boff, hoff))) <= 10.0


def test_mapping_round_trips_and_accepts_pongs():
    from host_sdk.board.client import Pong

    rng = np.random.default_rng(5)
    p, eps, boff, hoff = _session(rng, duration_s=20)
    fit = fit_board_clock([Pong(*map(int, row)) for row in p])
    assert fit.drift_ppm == pytest.approx(eps * 1e6, abs=1.0)
    h = np.array([hoff, hoff + 10**10], dtype=np.int64)
    b = fit.host_to_board_us(h)
    assert b.shape == (2,)
    assert np.allclose(fit.board_to_host_ns(b), h, atol=1.0)
    assert isinstance(fit.host_to_board_us(int(h[0])), float)
    assert fit.uncertainty_us() > 0 and np.isfinite(fit.asymmetry_bound_us)
    assert fit.asymmetry_bound_us >= 40        # half the minimum round trip of ≥ 100 µs


def test_short_sessions_give_offset_only():
    rng = np.random.default_rng(6)
    p, eps, boff, hoff = _session(rng, duration_s=1.0)
    fit = fit_board_clock(p[:3])
    assert fit.drift == 0.0
    assert abs(fit.offset_at_us(p[0, 0]) - _true_offset(p[0, 0], eps, boff, hoff)) < 300
    one = fit_board_clock(p[:1])
    assert abs(one.offset_at_us(p[0, 0]) - _true_offset(p[0, 0], eps, boff, hoff)) < 700


def test_errors_say_what_to_do():
    with pytest.raises(SyncError, match="no pings"):
        fit_board_clock(np.empty((0, 4), dtype=np.int64))
    with pytest.raises(SyncError, match=r"\(N, 4\)"):
        fit_board_clock(np.zeros((3, 3)))
    with pytest.raises(SyncError, match="no pings yet"):
        BoardClock().host_to_board_us(0)
    rng = np.random.default_rng(8)
    p, *_ = _session(rng)
    p = p.copy()
    p[:, 2:] = p[0, 2] + (p[:, 2:] - p[0, 2]) * 1.01     # a board clock 1% fast: wrong units or a bad crystal
    with pytest.raises(SyncError, match="ppm"):
        fit_board_clock(p)


def test_identity_clock():
    ident = ClockFit.identity()
    assert ident.host_to_board_us(5_000_000) == 5000.0
    assert ident.board_to_host_ns(5000) == 5_000_000.0


# --------------------------------------------------------------------------- online

def test_online_tracks_with_a_bounded_window():
    rng = np.random.default_rng(11)
    p, eps, boff, hoff = _session(rng, duration_s=300)
    bc = BoardClock(window_s=120, max_pings=1000)
    errs = []
    for i, row in enumerate(p):
        bc.add(row)
        assert len(bc) <= 1000
        t_s = (row[0] - hoff) / 1e9
        if t_s > 30 and i % 5 == 0:
            h = int(row[1])
            errs.append(abs(bc.offset_at_us(h) - _true_offset(h, eps, boff, hoff)))
    assert (p[-1, 1] - bc._pings[0][0]) <= 120e9 + 1e9
    p99 = float(np.percentile(errs, 99))
    log.info("online board clock error at the newest ping (after 30 s) p99 %.2f µs", p99)
    assert p99 <= 10.0
    assert bc.drift_ppm == pytest.approx(eps * 1e6, abs=0.5)


def test_online_equals_batch_on_the_same_window():
    rng = np.random.default_rng(12)
    p, *_ = _session(rng, duration_s=30)
    bc = BoardClock(window_s=1000)
    bc.add_many(p)
    ref = fit_board_clock(p)
    assert bc.fit.drift == pytest.approx(ref.drift, abs=1e-12)
    assert bc.fit.offset_us == pytest.approx(ref.offset_us, abs=1e-6)


@pytest.mark.parametrize("seed", range(4))
def test_envelope_line_is_the_lower_hulls_support_at_the_mean(seed):
    # Against the linear programme it solves: the highest line at mean(x) with no point below it.
    # Integer x repeats values (one device stamp twice: a re-sent frame), which the line must not cut.
    from scipy.optimize import linprog

    rng = np.random.default_rng(seed)
    for n in (2, 3, 40, 1500):
        x = np.round(rng.uniform(-50, 50, n)) if seed % 2 else rng.uniform(-1e7, 1e7, n)
        y = rng.exponential(100, n) + 3e-5 * x
        c, s, _ = envelope_line(x, y)
        xm = float(np.mean(x))
        lp = linprog([-1.0, -xm], A_ub=np.stack([np.ones(n), x], 1), b_ub=y, bounds=[(None, None)] * 2)
        assert lp.status == 0
        assert np.min(y - (c + s * x)) >= -1e-9 * np.max(np.abs(y))
        assert c + s * xm == pytest.approx(-lp.fun, rel=1e-9, abs=1e-9)
