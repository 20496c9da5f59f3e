"""Streaming association: the same answers as the batch form, bounded memory and latency."""

import logging
import zlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import synth
from synth import CameraSpec
from sync.associate import UNEXPECTED, associate
from sync.camclock import SyncParams
from sync.clock import fit_board_clock
from sync.errors import SyncError
from sync.numbering import Numbering, seq_runs
from sync.online import Assignment, CameraEvent, Dropped, OnlineAssociator

log = logging.getLogger(__name__)


def feed(tk, clock, on, seed=0, strobe_lag_us=(1_000, 30_000), jitter_us=20_000, probe=None, step_ns=None):
    """Interleave strobes and frames as a host would see them.

    Strobes reach the host 1–30 ms after their edge (in order); frames are handed
    over with up to jitter_us of extra, per-frame random delay (so out of order).
    step_ns: hand over what arrived in each step of that length in one add_batch, as the
    capture loop does (None: item by item).
    Returns (events, emit_host_ns) where emit_host_ns[i] is when event i came out.
    """
    rng = np.random.default_rng(seed)
    lag = rng.uniform(*strobe_lag_us, len(tk.strobe_seq))
    sh = np.maximum.accumulate(clock.board_to_host_ns(tk.strobe_t_board_us.astype(float) + lag))
    fh = tk.t_host_ns + rng.uniform(0, jitter_us * 1e3, len(tk.t_host_ns))
    when = np.concatenate([sh, fh])
    kind = np.concatenate([np.zeros(len(sh), int), np.ones(len(fh), int)])
    idx = np.concatenate([np.arange(len(sh)), np.arange(len(fh))])
    events, emit_at = [], []
    order = np.lexsort((idx, kind, when))
    if step_ns is not None:
        step = np.floor((when[order] - when[order[0]]) / step_ns)
        for part in np.split(order, np.flatnonzero(np.diff(step)) + 1):
            s = [(int(tk.strobe_seq[idx[j]]), int(tk.strobe_t_board_us[idx[j]])) for j in part if kind[j] == 0]
            f = [(tk.camera[i], int(tk.frame_seq[i]), int(tk.t_device[i]), int(tk.t_host_ns[i]), int(i))
                 for i in (idx[j] for j in part if kind[j] == 1)]
            out = on.add_batch(s, f)
            events += out
            emit_at += [when[part[-1]]] * len(out)
        order = order[:0]
    for n, j in enumerate(order):
        i = idx[j]
        if kind[j] == 0:
            out = on.add_strobe(int(tk.strobe_seq[i]), int(tk.strobe_t_board_us[i]))
        else:
            out = on.add_frame(tk.camera[i], int(tk.frame_seq[i]), int(tk.t_device[i]), int(tk.t_host_ns[i]),
                               frame_id=int(i))
        events += out
        emit_at += [when[j]] * len(out)
        if probe is not None and n % 997 == 0:
            probe(on)
    out = on.finish()
    events += out
    emit_at += [np.inf] * len(out)
    return events, np.array(emit_at)


def per_frame(events, n):
    seq = np.full(n, -9, np.int64)
    flags = np.full(n, -1, np.int64)
    conf = np.full(n, np.nan)
    count = np.zeros(n, int)
    for e in events:
        if isinstance(e, Assignment):
            seq[e.frame_id], flags[e.frame_id], conf[e.frame_id] = e.strobe_seq, e.flags, e.confidence
            count[e.frame_id] += 1
    return seq, flags, conf, count


SUMMARY_FIELDS = ("status", "n_frames", "n_assigned", "n_dropped", "n_duplicate", "n_late", "n_unexpected",
                  "n_seq_mismatch", "slips", "counter_offset", "first_seq")

SCENARIOS = {
    "clean": dict(n=10_000, cameras=4),
    "faults": dict(n=6_000, cameras=[CameraSpec("ok"), CameraSpec("slip", slips=((1500, 1), (4000, -2))),
                                     CameraSpec("other", free_run_hz=150.0), CameraSpec("near", free_run_hz=194.0),
                                     CameraSpec("dup", duplicate_rate=0.03, late_rate=0.02),
                                     CameraSpec("bad", outlier_rate=0.01)]),
    "reboot": dict(n=6_000, cameras=[CameraSpec("a", reset_at=2000), CameraSpec("b", late_rate=0.02)]),
    "short_counters": dict(n=6_000, cameras=[CameraSpec("a", device_bits=24, seq_bits=16),
                                             CameraSpec("b", device_bits=24, seq_bits=16, late_rate=0.05)],
                           params=SyncParams(device_bits=24, seq_bits=16)),
}


@pytest.mark.parametrize("step_ns", [None, 5_000_000], ids=["per-item", "per-5ms-step"])
@pytest.mark.parametrize("name", list(SCENARIOS))
def test_online_equals_batch(name, step_ns):
    sc = SCENARIOS[name]
    tk = synth.make_take(sc["n"], cameras=sc["cameras"], seed=zlib.crc32(name.encode()) % 1000)
    params = sc.get("params")
    clock = fit_board_clock(tk.pings)
    batch = associate(tk.strobe_seq, tk.strobe_t_board_us, tk.camera, tk.frame_seq, tk.t_device, tk.t_host_ns,
                      clock=clock, params=params)
    on = OnlineAssociator(clock, params)
    events, _ = feed(tk, clock, on, seed=1, step_ns=step_ns)
    seq, flags, conf, count = per_frame(events, len(tk.camera))
    assert np.all(count == 1)                             # every frame decided exactly once
    assert np.array_equal(seq, batch.strobe_seq)
    assert np.array_equal(flags, batch.flags)
    clean = batch.flags == 0
    assert np.max(np.abs(conf - batch.confidence)[clean]) <= 0.005     # the two forms' fits differ by ≪ 1 µs
    assert np.max(np.abs(conf - batch.confidence)) <= 0.05             # corrupt stamps far from any strobe
    summ = on.summary()
    for cam, b in batch.cameras.items():
        o = summ[cam]
        assert {f: getattr(o, f) for f in SUMMARY_FIELDS} == {f: getattr(b, f) for f in SUMMARY_FIELDS}, cam
        assert np.array_equal(o.dropped, b.dropped)
    dropped_events = {(e.camera, e.strobe_seq) for e in events if isinstance(e, Dropped)}
    for cam, b in batch.cameras.items():
        assert set(b.dropped.tolist()) <= {s for c, s in dropped_events if c == cam}
    slips = [(e.camera, e.strobe_seq, e.value) for e in events if isinstance(e, CameraEvent) and e.kind == "slip"]
    assert slips == sorted(slips, key=lambda x: (x[0], x[1])) or len({c for c, *_ in slips}) > 1
    assert sorted(slips) == sorted((c, s, k) for c, b in batch.cameras.items() for s, k in b.slips)


@pytest.mark.long
def test_online_equals_batch_over_1e5_strobes():
    tk = synth.make_take(100_000, cameras=[CameraSpec("a"), CameraSpec("b", late_rate=0.005, duplicate_rate=0.005),
                                           CameraSpec("c", slips=((40_000, 1),)), CameraSpec("d", reset_at=70_000)],
                         seed=24)
    clock = fit_board_clock(tk.pings)
    batch = associate(tk.strobe_seq, tk.strobe_t_board_us, tk.camera, tk.frame_seq, tk.t_device, tk.t_host_ns,
                      clock=clock)
    events, _ = feed(tk, clock, OnlineAssociator(clock), seed=4)
    seq, flags, conf, count = per_frame(events, len(tk.camera))
    assert np.all(count == 1)
    assert np.array_equal(seq, batch.strobe_seq) and np.array_equal(flags, batch.flags)
    assert np.array_equal(seq, tk.true_strobe)


def test_bounded_memory_and_latency():
    p = SyncParams()
    tk = synth.make_take(40_000, cameras=[CameraSpec("a", late_rate=0.005), CameraSpec("b", duplicate_rate=0.01)],
                         seed=21)
    clock = fit_board_clock(tk.pings)
    on = OnlineAssociator(clock, p)
    sizes = []

    def probe(o):
        cams = list(o._cams.values())
        sizes.append((len(o.table),
                      max((sum(map(len, c.pending.values())) + sum(map(len, c.late_pending.values())) for c in cams),
                          default=0),
                      max((len(c.has_primary) + len(c.dropped_set) for c in cams), default=0),
                      max((len(c.hist) for c in cams), default=0)))

    events, emit_at = feed(tk, clock, on, seed=2, probe=probe)
    sizes = np.array(sizes)
    rate = tk.rate_hz
    assert sizes[:, 0].max() <= (p.strobe_memory_s + 2) * rate          # strobes kept ~ strobe_memory_s
    assert sizes[:, 1].max() <= 2 * (p.late_us + p.reorder_us) / 1e6 * rate + 64    # pending ~ the decision lag
    assert sizes[:, 2].max() <= 2 * 5 * (p.strobe_memory_s + 2) * rate
    assert sizes[:, 3].max() <= p.fit_window
    # latency: on-time frames come out within late + reorder + strobe lag + a period of arriving
    arrival = tk.t_host_ns
    t0, t1 = tk.t_host_ns.min() + 3e9, tk.t_host_ns.max() - 1e9     # past the first lock, before the end
    lat = []
    for e, t in zip(events, emit_at):
        if isinstance(e, Assignment) and not tk.is_late[e.frame_id] and t0 < arrival[e.frame_id] < t1:
            lat.append((t - arrival[e.frame_id]) / 1e6)
    lat = np.array(lat)
    bound_ms = (p.late_us + p.reorder_us) / 1e3 + 30 + 20 + 1e3 / rate
    log.info("online decision latency: median %.0f ms, max %.0f ms (bound %.0f ms)", np.median(lat), lat.max(),
             bound_ms)
    assert lat.max() <= bound_ms


def test_online_catches_a_nominal_rate_free_runner():
    cams = [CameraSpec("good"), CameraSpec("fr", free_run_hz=200.0, drift_ppm=-40.0)]
    tk = synth.make_take(6_000, cameras=cams, seed=22, board_drift_ppm=60.0)
    clock = fit_board_clock(tk.pings)
    on = OnlineAssociator(clock)
    events, _ = feed(tk, clock, on, seed=3)
    kinds = [(e.camera, e.kind) for e in events if isinstance(e, CameraEvent)]
    assert ("fr", "free_running") in kinds and ("good", "free_running") not in kinds
    s = on.summary()
    assert s["fr"].status == "free_running" and s["good"].status == "locked"
    seq, flags, _, _ = per_frame(events, len(tk.camera))
    last = (tk.camera == "fr") & (tk.t_host_ns > tk.t_host_ns.max() - 10e9)
    assert np.all(flags[last] == UNEXPECTED)                # once recognised, all its frames are unexpected


def test_online_api_edges():
    tk = synth.make_take(1_000, cameras=1, seed=23)
    clock = fit_board_clock(tk.pings)
    on = OnlineAssociator(clock, cameras=["cam0", "absent"])
    out = on.add_strobes([(int(s), int(t)) for s, t in zip(tk.strobe_seq[:50], tk.strobe_t_board_us[:50])])
    assert out == []
    on.add(("cam0", int(tk.frame_seq[0]), int(tk.t_device[0]), int(tk.t_host_ns[0]), None))
    on.advance(int(tk.t_host_ns[0]) + 10**10)
    on.finish()
    assert on.summary()["absent"].status == "no_frames"
    with pytest.raises(SyncError, match="finish"):
        on.add_strobe(51, 0)


@settings(max_examples=200, deadline=None)
@given(k=st.lists(st.sampled_from([0, 0, 0, 0, 1, 2, -1, 5]), min_size=0, max_size=40),
       confirm=st.integers(1, 4))
def test_numbering_online_twin_decides_like_the_batch_runs(k, confirm):
    k = np.array(k, dtype=np.int64)
    mism, slips, _, k0 = seq_runs(k, confirm)
    num = Numbering(confirm)
    flags = {}
    slip_on = []
    for i, v in enumerate(k):
        for rec, f, dk in num.push(i, int(v)):
            flags[rec] = f
            if dk is not None:
                slip_on.append((rec, dk))
    for rec, f, dk in num.flush():
        flags[rec] = f
        if dk is not None:
            slip_on.append((rec, dk))
    assert sorted(flags) == list(range(len(k)))
    assert [bool(flags[i] & 8) for i in range(len(k))] == list(mism)
    assert slip_on == slips
    assert num.k0 == k0
