"""The board clock figure as sync-test and `board ping --json` report it (sync.report.clock_figure):
on synthetic pings with known one-way delays, the offset error is within the stated uncertainty
where the paths are symmetric, and is half the asymmetry, within the stated bound, where not."""

from pathlib import Path

import numpy as np
import pytest

from synth import ping_stamps
from sync.clock import drift_sigma, fit_board_clock
from sync.report import BOARD_CLOCK_MEANING, clock_figure

BOFF, HOFF, DRIFT = 5e9, 10**13, 20e-6


def pings(rng, reply_slower_us=0.0):
    tau = np.sort(rng.uniform(0, 60e6, 600))
    p = ping_stamps(rng, tau, BOFF, DRIFT, HOFF, spike_prob=0.2)
    p[:, 1] += int(round(reply_slower_us * 1000))  # every reply takes this much longer
    return p


def error_us(fit):
    h = HOFF + 30_000_000_000  # the window's middle
    truth = BOFF + DRIFT * 30e6 - HOFF / 1e3
    return float(fit.offset_at_us(h) - truth)


@pytest.mark.parametrize("seed", range(5))
def test_symmetric_paths_error_within_the_stated_uncertainty(seed):
    fit = fit_board_clock(pings(np.random.default_rng(seed)))
    fig = clock_figure(fit)
    assert abs(error_us(fit)) <= 3 * fig["offset_uncertainty_us"]
    assert abs(error_us(fit)) <= 10.0  # the symmetric-link target: 10 µs


@pytest.mark.parametrize("asym", [20.0, 60.0])
def test_an_asymmetric_link_biases_the_offset_by_half_the_asymmetry_within_the_bound(asym):
    fit = fit_board_clock(pings(np.random.default_rng(11), reply_slower_us=asym))
    fig = clock_figure(fit)
    e = error_us(fit)
    assert abs(abs(e) - asym / 2) <= 5.0  # what no two-way method can remove
    assert abs(e) <= fig["offset_asymmetry_bound_us"]
    assert fig["offset_uncertainty_us"] < asym / 2  # the statistical figure alone would hide it


def test_the_figure_says_what_it_means():
    fig = clock_figure(fit_board_clock(pings(np.random.default_rng(2))))
    assert set(fig) == {"offset_us", "offset_uncertainty_us", "offset_asymmetry_bound_us", "drift_ppm", "pings",
                        "meaning"}
    assert fig["meaning"] == BOARD_CLOCK_MEANING
    assert "asymmetry" in fig["meaning"] and "LED timecode" in fig["meaning"]


def test_drift_standard_error_is_calibrated():
    # 4 s of pings at 200 Hz, boards up to ±1000 ppm: the error over the stated σ is ~N(0, 1), neither
    # hiding a bias (every run within 4 σ) nor vacuous (its rms not far below 1)
    z = []
    for seed in range(20):
        rng = np.random.default_rng(seed)
        drift = rng.uniform(-1000e-6, 1000e-6)
        p = ping_stamps(rng, np.sort(rng.uniform(0, 4e6, 800)), BOFF, drift, HOFF, spike_prob=0.2)
        fit = fit_board_clock(p)
        sigma = drift_sigma(p, fit)
        assert sigma >= fit.sigma_drift and sigma * 1e6 < 2
        z.append((fit.drift - drift) / sigma)
    z = np.array(z)
    assert np.abs(z).max() <= 4
    assert 0.5 <= np.sqrt(np.mean(z ** 2)) <= 1.5


DELAYS = Path(__file__).parent / "data" / "sim_ping_delays.csv"


def replayed_pings(rows: np.ndarray, drift: float) -> np.ndarray:
    """Pings of a board running `drift` against the host whose one-way delays are those recorded,
    (n, 5) run, t_us, out_us, back_us, turn_us -> (n, 4) host_send_ns, host_recv_ns, board_rx_us, board_tx_us."""
    t1 = rows[:, 1]
    t2 = BOFF + (1 + drift) * (t1 + rows[:, 2])
    t3 = t2 + rows[:, 4]
    t4 = (t3 - BOFF) / (1 + drift) + rows[:, 3]
    return np.stack([HOFF + np.round(t1 * 1e3), HOFF + np.round(t4 * 1e3), np.floor(t2), np.floor(t3)],
                    axis=1).astype(np.int64)


def test_drift_standard_error_covers_the_delay_floors_of_a_loaded_rig():
    # The one-way delays of 8 sync-test runs on the simulated rig, as the mock board's exact clock
    # measured them: the host->board delay's floor steps from ~50-90 µs to hundreds of µs once the
    # cameras render (the board's thread then waits for the interpreter lock), the reply's by tens.
    # A floor that moves in one direction only is an asymmetry no two-way fit sees; it tilted one
    # run's drift by 20 ppm, 2.6 times the bootstrap's σ.  Every run's estimate, at three board
    # drifts, must lie within 4 σ of the truth, by a σ that stays useful.
    data = np.loadtxt(DELAYS, delimiter=",", skiprows=5)
    z, sigmas = [], []
    for run in np.unique(data[:, 0]):
        rows = data[data[:, 0] == run]
        for drift in (-1000e-6, 100e-6, 1000e-6):
            p = replayed_pings(rows, drift)
            fit = fit_board_clock(p)
            sigma = drift_sigma(p, fit)
            z.append((fit.drift - drift) / sigma)
            sigmas.append(sigma * 1e6)
    z, sigmas = np.array(z), np.array(sigmas)
    assert np.abs(z).max() <= 4, z
    assert np.median(sigmas) < 5 and sigmas.max() < 25, sigmas   # still tells a 20 ppm crystal from a true one
