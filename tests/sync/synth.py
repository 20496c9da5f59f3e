"""Synthetic ground truth for the sync tests: a board, its pings, and N cameras.

True time τ is the host clock (µs).  The board clock reads
``board_off + (1 + board_drift)·τ`` and strobes on its own lattice; each camera
has a device clock ``dev_off + (1 + drift)·τ`` that wraps at 2**device_bits µs
(placed so the run crosses a wrap), stamps each exposure ``trigger_latency_us``
late with Gaussian jitter, loses ``drop_rate`` of its frames in transport (its
counter still counts them), and delivers to the host ``arrival_latency_us`` +
U(0, arrival_jitter_us) after exposure.  Faults: numbering slips, free running at
F Hz, duplicated (re-sent) frames, late frames, corrupt timestamps, a reboot
(device clock and counter restart mid-take).

Everything is vectorised; 10^6 strobes × 4 cameras take a few seconds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class CameraSpec:
    name: str
    drift_ppm: float | None = None          # None: U(−50, 50)
    trigger_latency_us: float | None = None  # None: U(100, 2000)
    jitter_us: float = 3.0
    drop_rate: float = 0.01
    arrival_latency_us: float | None = None  # None: U(1000, 4000)
    arrival_jitter_us: float = 5000.0
    late_rate: float = 0.0
    late_extra_us: tuple[float, float] = (80e3, 400e3)
    duplicate_rate: float = 0.0
    outlier_rate: float = 0.0
    slips: tuple[tuple[int, int], ...] = ()   # (strobe index from which, K): counter jumps K ahead
    free_run_hz: float | None = None
    seq_start: int | None = None             # None: random
    device_bits: int = 32
    seq_bits: int = 32
    wrap_at: float | None = None             # fraction of the run where the device counter wraps; None: U(.2,.8)
    start_index: int = 0                     # first strobe index this camera sees
    reset_at: int | None = None              # strobe index where the camera reboots: clock and counter restart


@dataclass
class Take:
    rate_hz: float
    strobe_seq: np.ndarray        # (S,) int64
    strobe_t_board_us: np.ndarray  # (S,) int64
    names: list[str]
    camera: np.ndarray            # (F,) object (camera names), in host-arrival order
    frame_seq: np.ndarray         # (F,) int64, raw (wrapped) camera counter
    t_device: np.ndarray          # (F,) int64, raw (wrapped) device µs
    t_host_ns: np.ndarray         # (F,) int64
    true_strobe: np.ndarray       # (F,) int64 board seq, −1 for frames of no strobe
    is_dup: np.ndarray            # (F,) bool: the re-sent copy
    is_late: np.ndarray           # (F,) bool
    is_outlier: np.ndarray        # (F,) bool: corrupt timestamp
    pings: np.ndarray             # (P, 4) int64 host_send_ns, host_recv_ns, board_rx_us, board_tx_us
    board_off_us: float
    board_drift: float
    host_off_ns: int
    dev_line: dict = field(default_factory=dict)   # name -> (alpha, beta, dev_epoch): board = α + β·t_dev_unwrapped
    dropped: dict = field(default_factory=dict)    # name -> (n,) strobe seqs with no frame of that camera
    specs: dict = field(default_factory=dict)

    def true_offset_us(self, host_ns) -> np.ndarray:
        """board µs − host µs at host_ns (truth)."""
        tau = (np.asarray(host_ns, dtype=np.float64) - self.host_off_ns) / 1e3
        return self.board_off_us + self.board_drift * tau - self.host_off_ns / 1e3


def ping_stamps(rng, tau_us: np.ndarray, board_off_us: float, board_drift: float, host_off_ns: int,
                one_way_us=(50.0, 200.0), spike_us: float = 1000.0, spike_prob: float = 1.0,
                turnaround_us=(5.0, 40.0)) -> np.ndarray:
    """Ping exchanges sent at true times tau_us: (P, 4) int64.

    Each direction: U(one_way_us) one-sided latency; with probability spike_prob one
    randomly chosen direction gets an extra U(0, spike_us).
    """
    n = len(tau_us)
    f = rng.uniform(*one_way_us, n)
    r = rng.uniform(*one_way_us, n)
    extra = rng.uniform(0, spike_us, n) * (rng.random(n) < spike_prob)
    side = rng.random(n) < 0.5
    f = f + np.where(side, extra, 0.0)
    r = r + np.where(side, 0.0, extra)
    turn = rng.uniform(*turnaround_us, n)
    board = lambda tau: board_off_us + (1 + board_drift) * tau
    t1 = tau_us
    t2 = board(t1 + f)
    t3 = t2 + turn
    t4 = (t3 - board_off_us) / (1 + board_drift) + r
    out = np.empty((n, 4), dtype=np.int64)
    out[:, 0] = host_off_ns + np.round(t1 * 1e3).astype(np.int64)
    out[:, 1] = host_off_ns + np.round(t4 * 1e3).astype(np.int64)
    out[:, 2] = np.floor(t2).astype(np.int64)
    out[:, 3] = np.floor(t3).astype(np.int64)
    return out


def make_take(n_strobes: int = 10_000, rate_hz: float = 200.0, cameras=4, *, seed: int = 0,
              board_drift_ppm: float | None = None, strobe_jitter_us: float = 0.5,
              ping_hz: float = 10.0, **camera_defaults) -> Take:
    """A whole take: strobes, pings and the frames of every camera, in host-arrival order.

    cameras: an int (that many default cameras "cam0".."camN-1") or a list of CameraSpec.
    camera_defaults: CameraSpec fields applied to default cameras.
    """
    rng = np.random.default_rng(seed)
    if isinstance(cameras, int):
        cameras = [CameraSpec("cam%d" % i, **camera_defaults) for i in range(cameras)]
    eps_b = (rng.uniform(-100, 100) if board_drift_ppm is None else board_drift_ppm) * 1e-6
    board_off = float(rng.integers(10**9, 10**11))
    host_off = int(rng.integers(10**12, 10**15))
    period = 1e6 / rate_hz
    k = np.arange(n_strobes, dtype=np.int64)
    b0 = board_off + 1e6 * rng.uniform(2, 5)
    t_b = np.round(b0 + k * period + rng.normal(0, strobe_jitter_us, n_strobes)).astype(np.int64)
    tau_s = (t_b - board_off) / (1 + eps_b)            # true (host) µs of each strobe
    t_end = tau_s[-1]

    n_p = int((t_end + 5e6) / 1e6 * ping_hz)
    tau_p = np.sort(rng.uniform(0, t_end + 5e6, n_p))
    pings = ping_stamps(rng, tau_p, board_off, eps_b, host_off)

    cams, fseq, tdev, thost, truth, dup, late, outl = [], [], [], [], [], [], [], []
    lines, dropped, specs = {}, {}, {}
    for c in cameras:
        specs[c.name] = c
        eps_d = (rng.uniform(-50, 50) if c.drift_ppm is None else c.drift_ppm) * 1e-6
        lat_t = rng.uniform(100, 2000) if c.trigger_latency_us is None else c.trigger_latency_us
        lat_a = rng.uniform(1000, 4000) if c.arrival_latency_us is None else c.arrival_latency_us
        dmod = 2.0 ** c.device_bits
        wrap_frac = rng.uniform(0.2, 0.8) if c.wrap_at is None else c.wrap_at
        tau_w = tau_s[c.start_index] + wrap_frac * (t_end - tau_s[c.start_index])
        # the device reading crosses a multiple of 2**bits at tau_w; it starts inside [0, 2**bits)
        m = max(1.0, np.ceil((1 + eps_d) * (tau_w - tau_s[c.start_index]) / dmod))
        dev_off = m * dmod - (1 + eps_d) * tau_w - lat_t
        beta = (1 + eps_b) / (1 + eps_d)
        alpha = board_off - beta * (dev_off + lat_t)
        lines[c.name] = (alpha, beta)
        s0 = int(rng.integers(0, 2**c.seq_bits)) if c.seq_start is None else c.seq_start
        if c.free_run_hz:
            p_dev = 1e6 / c.free_run_hz
            d_first = dev_off + (1 + eps_d) * tau_s[c.start_index] + rng.uniform(0, p_dev)
            n_f = int(((1 + eps_d) * (t_end - tau_s[c.start_index])) / p_dev)
            j = np.arange(n_f, dtype=np.int64)
            t_true = d_first + j * p_dev
            tau = (t_true - dev_off) / (1 + eps_d)
            ts = t_true + lat_t + rng.normal(0, c.jitter_us, n_f)
            seqc = s0 + j
            tru = np.full(n_f, -1, dtype=np.int64)
            dropped[c.name] = np.empty(0, dtype=np.int64)
        else:
            idx = k[c.start_index:]
            tau = tau_s[idx]
            ts = dev_off + (1 + eps_d) * tau + lat_t + rng.normal(0, c.jitter_us, len(idx))
            seqc = s0 + (idx - c.start_index)
            for pos, kk in c.slips:
                seqc = np.where(idx >= pos, seqc + kk, seqc)
            if c.reset_at is not None:
                after = idx >= c.reset_at
                ts = np.where(after, ts + rng.uniform(0, dmod), ts)
                seqc = np.where(after, idx - c.reset_at, seqc)
            tru = idx.copy()
            keep = rng.random(len(idx)) >= c.drop_rate
            dropped[c.name] = idx[~keep]
            tau, ts, seqc, tru = tau[keep], ts[keep], seqc[keep], tru[keep]
        n = len(tau)
        arr = tau + lat_a + rng.uniform(0, c.arrival_jitter_us, n)
        is_late = rng.random(n) < c.late_rate
        arr = arr + np.where(is_late, rng.uniform(*c.late_extra_us, n), 0.0)
        is_out = rng.random(n) < c.outlier_rate
        if is_out.any():
            jump = rng.uniform(20e3, 5e6, n) * rng.choice([-1, 1], n)
            ts = np.where(is_out, ts + jump, ts)
        ts = np.round(ts).astype(np.int64)
        is_dup = np.zeros(n, dtype=bool)
        dsel = np.flatnonzero(rng.random(n) < c.duplicate_rate)
        if len(dsel):
            tau = np.concatenate([tau, tau[dsel]])
            ts = np.concatenate([ts, ts[dsel]])
            seqc = np.concatenate([seqc, seqc[dsel]])
            tru = np.concatenate([tru, tru[dsel]])
            arr = np.concatenate([arr, arr[dsel] + rng.uniform(200, 10_000, len(dsel))])
            is_late = np.concatenate([is_late, is_late[dsel]])
            is_out = np.concatenate([is_out, is_out[dsel]])
            is_dup = np.concatenate([is_dup, np.ones(len(dsel), dtype=bool)])
        cams.append(np.full(len(ts), c.name, dtype=object))
        fseq.append(np.mod(seqc, 2 ** c.seq_bits).astype(np.int64))
        tdev.append(np.mod(ts, np.int64(2) ** c.device_bits).astype(np.int64))
        thost.append(host_off + np.round(arr * 1e3).astype(np.int64))
        truth.append(np.where(is_out, -2, tru))
        dup.append(is_dup)
        late.append(is_late)
        outl.append(is_out)
    cam = np.concatenate(cams)
    th = np.concatenate(thost)
    o = np.argsort(th, kind="stable")
    return Take(rate_hz, k + 0, t_b, [c.name for c in cameras], cam[o], np.concatenate(fseq)[o],
                np.concatenate(tdev)[o], th[o], np.concatenate(truth)[o], np.concatenate(dup)[o],
                np.concatenate(late)[o], np.concatenate(outl)[o], pings, board_off, eps_b, host_off,
                lines, dropped, specs)
