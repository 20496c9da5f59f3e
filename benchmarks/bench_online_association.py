"""Online association's cost: one decision pass per item against one per capture-loop step.

The capture loop hands the associator what arrived since its last step (every ~5 ms); the
online associator decides pending strobes on every call, so fed item by item it looks at every
camera's pending strobes once per frame.  Here one synthetic take (8 cameras at 240 Hz, 20 s,
tests/sync/synth.py) goes through OnlineAssociator three ways in the same process: per item,
batched by 5 ms of arrival (``add_batch``), and the batch associator (``sync.associate``, the
offline form, the named peer). Placements must agree; the ratios are printed.

    python benchmarks/bench_online_association.py
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests" / "sync"))
import synth  # noqa: E402

from sync.associate import UNEXPECTED, associate  # noqa: E402
from sync.clock import fit_board_clock  # noqa: E402
from sync.online import Assignment, OnlineAssociator  # noqa: E402

STEP_NS = 5_000_000


def stream(tk, clock):
    """(host_ns, kind, item) in arrival order: strobes reach the host 1 ms after their edge."""
    s_host = np.asarray(clock.board_to_host_ns(tk.strobe_t_board_us.astype(np.float64))).astype(np.int64) + 1_000_000
    items = [(int(h), 0, (int(q), int(t))) for h, q, t in zip(s_host, tk.strobe_seq, tk.strobe_t_board_us)]
    items += [(int(tk.t_host_ns[i]), 1, (tk.camera[i], int(tk.frame_seq[i]), int(tk.t_device[i]), int(tk.t_host_ns[i]), i))
              for i in range(len(tk.camera))]
    items.sort(key=lambda x: (x[0], x[1]))
    return items


def placed(events, n):
    seq = np.full(n, -2, np.int64)
    for e in events:
        if isinstance(e, Assignment):
            seq[e.frame_id] = -1 if e.flags & UNEXPECTED else e.strobe_seq
    return seq


def per_item(items, clock, names):
    a = OnlineAssociator(clock, cameras=names)
    out = []
    for _, kind, it in items:
        out += a.add_strobe(*it) if kind == 0 else a.add_frame(*it)
    return out + a.finish()


def batched(items, clock, names):
    a = OnlineAssociator(clock, cameras=names)
    out, i = [], 0
    while i < len(items):
        end = items[i][0] + STEP_NS
        j = i
        while j < len(items) and items[j][0] < end:
            j += 1
        step = items[i:j]
        out += a.add_batch([it for _, k, it in step if k == 0], [it for _, k, it in step if k == 1])
        i = j
    return out + a.finish()


def timed(fn, reps=3):
    best, res = np.inf, None
    for _ in range(reps):
        t0 = time.process_time()
        res = fn()
        best = min(best, time.process_time() - t0)
    return best, res


def main() -> None:
    tk = synth.make_take(4800, rate_hz=240.0, cameras=8, seed=3, drop_rate=0.01)
    clock = fit_board_clock(tk.pings)
    items = stream(tk, clock)
    n = len(tk.camera)
    c_item, ev_item = timed(lambda: per_item(items, clock, tk.names))
    c_batch, ev_batch = timed(lambda: batched(items, clock, tk.names))
    c_peer, assoc = timed(lambda: associate(tk.strobe_seq, tk.strobe_t_board_us, tk.camera, tk.frame_seq,
                                            tk.t_device, tk.t_host_ns, clock=clock, cameras=tk.names))
    s_item, s_batch = placed(ev_item, n), placed(ev_batch, n)
    agree = np.array_equal(s_item, s_batch) and np.array_equal(s_batch, np.where(assoc.strobe_seq < 0, -1, assoc.strobe_seq))
    ok = np.mean(s_batch == tk.true_strobe)
    print(f"{n} frames, 8 cameras x 240 Hz x 20 s; placements agree: {agree}; on the true strobe: {100 * ok:.2f} %")
    for name, c in (("online, per item", c_item), ("online, per 5 ms step", c_batch), ("batch associate (peer)", c_peer)):
        print(f"{name:24s} {c:6.2f} s CPU  {1e6 * c / n:6.1f} µs/frame  {c / c_peer:5.2f}x the peer")
    print(f"ratio per item / per step: {c_item / c_batch:.2f}x")


if __name__ == "__main__":
    main()
