"""Camera device clock → board clock: lattice lock, anchor, tracking; the strobe table."""

import logging

import numpy as np
import pytest

import synth
from synth import CameraSpec
from sync.associate import associate
from sync.camclock import SyncParams, fit_camera_clock
from sync.clock import fit_board_clock, unwrap
from sync.errors import SyncError
from sync.strobes import StrobeTable

log = logging.getLogger(__name__)

# Stated tolerances of the camera clock fit (20 000 strobes at 200 Hz, 3 µs stamp jitter).
MAP_TOL_US = 0.5        # device → board mapping, worst frame of the run
DRIFT_TOL_PPM = 0.01


def _fit(tk, name, params=None):
    clock = fit_board_clock(tk.pings)
    m = tk.camera == name
    arr = clock.host_to_board_us(tk.t_host_ns[m])
    return fit_camera_clock(tk.t_device[m], tk.strobe_seq, tk.strobe_t_board_us, arr, frame_seq=tk.frame_seq[m],
                            params=params), m


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fit_recovers_offset_and_drift_across_a_wrap(seed):
    cams = [CameraSpec("a", drift_ppm=-50.0, drop_rate=0.05), CameraSpec("b", drift_ppm=50.0, outlier_rate=0.002),
            CameraSpec("c", trigger_latency_us=4000.0, late_rate=0.01)]
    tk = synth.make_take(20_000, cameras=cams, seed=seed)
    for name in tk.names:
        fit, m = _fit(tk, name)
        alpha, beta = tk.dev_line[name]
        u = unwrap(tk.t_device[m], 32)
        ok = ~tk.is_outlier[m]
        assert u[ok].min() < 2**32 < u[ok].max()          # the run crosses the device counter's wrap
        err = fit.device_to_board_us(u[ok]) - (alpha + beta * u[ok])
        derr = abs(fit.drift - (beta - 1)) * 1e6
        log.info("camera %s: mapping error max %.3f µs, drift error %.5f ppm", name, np.abs(err).max(), derr)
        assert np.abs(err).max() <= MAP_TOL_US
        assert derr <= DRIFT_TOL_PPM
        assert fit.residual_rms_us == pytest.approx(3.0, rel=0.3)
        b = fit.device_to_board_us(u[ok][:5])
        assert np.allclose(fit.board_to_device(b), u[ok][:5], atol=1e-3)


def test_short_counter_wraps_many_times():
    cams = [CameraSpec("c24", device_bits=24, seq_bits=16)]      # 16.8 s and 65536 frames per wrap
    tk = synth.make_take(30_000, cameras=cams, seed=4)
    p = SyncParams(device_bits=24, seq_bits=16)
    fit, m = _fit(tk, "c24", p)
    alpha, beta = tk.dev_line["c24"]
    assert abs(fit.drift - (beta - 1)) * 1e6 <= DRIFT_TOL_PPM
    clock = fit_board_clock(tk.pings)
    a = associate(tk.strobe_seq, tk.strobe_t_board_us, tk.camera, tk.frame_seq, tk.t_device, tk.t_host_ns,
                  clock=clock, params=p)
    assert np.array_equal(a.strobe_seq, tk.true_strobe)
    assert a.cameras["c24"].slips == []


def test_device_ticks_other_than_microseconds():
    tk = synth.make_take(5_000, cameras=[CameraSpec("ns")], seed=5)
    t_ns = unwrap(tk.t_device, 32) * 1000 + 123          # the same camera stamping in ns, 64-bit
    clock = fit_board_clock(tk.pings)
    p = SyncParams(device_bits=None, device_ticks_per_us=1000.0)
    fit = fit_camera_clock(t_ns, tk.strobe_seq, tk.strobe_t_board_us, clock.host_to_board_us(tk.t_host_ns),
                           params=p)
    alpha, beta = tk.dev_line["ns"]
    u = (t_ns - 123) / 1000
    assert np.abs(fit.device_to_board_us(t_ns) - (alpha + beta * u)).max() <= MAP_TOL_US


def test_free_running_camera_does_not_fit():
    tk = synth.make_take(3_000, cameras=[CameraSpec("fr", free_run_hz=150.0)], seed=6)
    with pytest.raises(SyncError, match="does not lock"):
        _fit(tk, "fr")


def test_anchor_needs_the_latency_floor_hint_when_delivery_exceeds_a_period():
    """The anchor assumes the fastest exposure→host delivery is below min_latency_us + one period."""
    cams = [CameraSpec("slow", arrival_latency_us=7_000.0, seq_start=0)]          # 7 ms floor, 5 ms period
    tk = synth.make_take(4_000, cameras=cams, seed=7)
    clock = fit_board_clock(tk.pings)
    args = (tk.strobe_seq, tk.strobe_t_board_us, tk.camera, tk.frame_seq, tk.t_device, tk.t_host_ns)
    naive = associate(*args, clock=clock)
    inside = tk.true_strobe < tk.strobe_seq[-1]
    assert np.all(naive.strobe_seq[inside] == tk.true_strobe[inside] + 1)     # one strobe late, as documented
    hinted = associate(*args, clock=clock, params=SyncParams(min_latency_us=5_000.0))
    assert np.array_equal(hinted.strobe_seq, tk.true_strobe)
    # or: counters known to start aligned with the strobes
    by_counter = associate(*args, clock=clock, params=SyncParams(counter_offset=int(tk.specs["slow"].seq_start)))
    assert np.array_equal(by_counter.strobe_seq, tk.true_strobe)
    assert by_counter.cameras["slow"].counter_offset == tk.specs["slow"].seq_start


# --------------------------------------------------------------------------- strobe table

def test_strobe_table_fills_gaps_and_answers_lattice_queries():
    seq = np.array([0, 1, 2, 5, 6, 7, 20_000, 20_001])
    t = 1_000_000 + seq * 5000
    tab = StrobeTable.from_arrays(seq, t, max_fill=100)
    assert tab.period_us == pytest.approx(5000.0)
    assert list(tab.seq[:8]) == [0, 1, 2, 3, 4, 5, 6, 7]          # 3, 4 filled; the long gap is not
    assert list(tab.reported[:8]) == [True] * 3 + [False] * 2 + [True] * 3
    s, res, rep = tab.nearest(np.array([15_100.0, 17_400.0]))
    assert list(s) == [3, 3] and not rep.any()
    assert np.allclose(res, [100.0, 2400.0])
    assert list(tab.seq_floor(np.array([-1.0, 0.0, 4999.0, 1e12]))) == [-1, 0, 0, int(1e12 // 5000)]
    assert tab.time_at(20_001) == pytest.approx(20_001 * 5000.0)
    assert tab.time_at(30) == pytest.approx(30 * 5000.0)            # lattice, not in the table
    with pytest.raises(SyncError, match="increase"):
        StrobeTable.from_arrays([0, 1, 2], [10, 5, 20])
    with pytest.raises(SyncError, match="at least 2"):
        StrobeTable.from_arrays([0], [10])


def test_strobe_table_online_growth_matches_batch():
    rng = np.random.default_rng(8)
    seq = np.sort(rng.choice(np.arange(5000), 4800, replace=False))
    t = 7_000_000 + seq * 4167 + rng.integers(-1, 2, len(seq))
    ref = StrobeTable.from_arrays(seq, t)
    tab = StrobeTable()
    for s, v in zip(seq, t):
        tab.add(int(s), int(v))
    assert np.array_equal(tab.seq, ref.seq)
    assert np.allclose(tab.t, ref.t)
    assert np.array_equal(tab.reported, ref.reported)
    tab.evict_before_time(float(tab.t[3000]))
    assert int(tab.seq[0]) == int(ref.seq[3000])
    assert tab.period_us == pytest.approx(ref.period_us)


@pytest.mark.parametrize("jitter_us", [0.0, 3.0])
@pytest.mark.parametrize("n_strobes", [480, 2400])
def test_drift_standard_error_covers_the_truth(jitter_us, n_strobes):
    # 240 Hz: a period of no whole µs, so the stamps' rounding walks slowly against the strobes;
    # with clean stamps over 2 s that alone puts the rate 9 least-squares σ off, which the stated
    # σ (least squares and the rounding's bound) covers; and it stays tight enough to show a bias.
    for seed in range(4):
        tk = synth.make_take(n_strobes, rate_hz=240.0, cameras=[CameraSpec("a", jitter_us=jitter_us)], seed=seed,
                             strobe_jitter_us=0.0)
        fit, _ = _fit(tk, "a")
        beta = tk.dev_line["a"][1]
        assert 0 < fit.drift_sigma_ppm < 0.5
        assert abs(fit.drift - (beta - 1)) <= 4 * fit.drift_sigma, (fit.drift_ppm, (beta - 1) * 1e6, fit.drift_sigma_ppm)
