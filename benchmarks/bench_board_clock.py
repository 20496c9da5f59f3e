"""Board clock fit: accuracy and cost of the quantile-envelope fit against the min-delay hull.

The peer is the classic estimator (Moon-Skelly-Towsley lower hull per direction), run on the
same pings in the same process. Pings come from the synthetic latency model in tests/sync/synth.py
plus rare impossibly fast pings, the case that tilts a hull.

    python benchmarks/bench_board_clock.py
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests" / "sync"))
from synth import ping_stamps  # noqa: E402

from sync.clock import envelope_line, fit_board_clock  # noqa: E402


def hull_fit(p: np.ndarray):
    """The peer: supporting lines of each direction's hull, averaged (returns offset(x_ns))."""
    x1 = (p[:, 0] - p[0, 0]) / 1e3
    x4 = (p[:, 1] - p[0, 0]) / 1e3
    upper = p[:, 2] - p[0, 2] - x1
    lower = p[:, 3] - p[0, 2] - x4
    xm = float(np.mean(np.r_[x1, x4]))
    au, du, _ = envelope_line(x1 - xm, upper)
    al, dl, _ = envelope_line(x4 - xm, -lower)
    a, d = (au - al) / 2, (du - dl) / 2
    return lambda h: p[0, 2] + a + d * ((h - p[0, 0]) / 1e3 - xm) - p[0, 0] / 1e3


def main() -> None:
    rng = np.random.default_rng(1)
    n, dur_s = 4096, 410.0
    eps, boff, hoff = 37e-6, 5e9, 10**13
    tau = np.sort(rng.uniform(0, dur_s * 1e6, n))
    p = ping_stamps(rng, tau, boff, eps, hoff)
    fast = rng.choice(n, 4, replace=False)
    p[fast[:2], 2:] -= 45  # two requests seen 45 µs early
    h = hoff + np.linspace(0, dur_s * 1e9, 200).astype(np.int64)
    truth = boff + eps * (h - hoff) / 1e3 - hoff / 1e3
    res = {}
    for name, fit in (("quantile fit", lambda: fit_board_clock(p).offset_at_us), ("hull (peer)", lambda: hull_fit(p))):
        t0 = time.perf_counter()
        for _ in range(5):
            f = fit()
        cost = (time.perf_counter() - t0) / 5
        p99 = float(np.percentile(np.abs(np.asarray(f(h)) - truth), 99))
        res[name] = (cost, p99)
        print(f"{name:14s} {n} pings: fit {cost * 1e3:6.1f} ms, offset error p99 {p99:5.1f} µs")
    (c_q, e_q), (c_h, e_h) = res["quantile fit"], res["hull (peer)"]
    print(f"ratio hull/quantile: cost {c_h / c_q:.1f}x, p99 error {e_h / max(e_q, 1e-9):.1f}x")


if __name__ == "__main__":
    main()
