"""Batch frame ↔ strobe association on synthetic takes with ground truth."""

import logging

import numpy as np
import pytest

import synth
from synth import CameraSpec
from sync.associate import (DUPLICATE, LATE, SEQ_MISMATCH, SLIP, STROBE_MISSING, UNEXPECTED, associate,
                            associate_frames, flag_names)
from sync.camclock import SyncParams
from sync.clock import fit_board_clock, unwrap
from sync.errors import SyncError
from sync.types import Frame, Strobe

log = logging.getLogger(__name__)


def run(tk, **kw):
    clock = fit_board_clock(tk.pings)
    return associate(tk.strobe_seq, tk.strobe_t_board_us, tk.camera, tk.frame_seq, tk.t_device, tk.t_host_ns,
                     clock=clock, **kw)


def errors(a, tk) -> int:
    """Frames assigned to anything but their true strobe (corrupt-stamp frames judged separately)."""
    judged = tk.true_strobe != -2
    return int(np.sum((a.strobe_seq != tk.true_strobe) & judged))


def check_clean_take(tk, a):
    assert errors(a, tk) == 0
    assert np.all(a.flags == 0), {flag_names(f)[0] for f in a.flags[a.flags != 0]}
    for name in tk.names:
        s = a.cameras[name]
        assert s.status == "locked" and s.slips == [] and s.n_unexpected == 0
        assert np.array_equal(s.dropped, tk.dropped[name])
        m = tk.camera == name
        u = unwrap(tk.t_device[m], 32)
        assert u.min() < 2**32 < u.max()                     # across a wrap of the 32-bit µs counter
    assert a.confidence.min() > 0.9


def test_zero_errors_over_1e5_strobes():
    """4 cameras, 1% drops each, 5 ms host-arrival jitter, ±50 ppm device clocks, 32-bit wrap mid-run."""
    tk = synth.make_take(100_000, rate_hz=200.0, cameras=4, seed=100, drop_rate=0.01, arrival_jitter_us=5000.0)
    a = run(tk)
    check_clean_take(tk, a)
    log.info("1e5 strobes × 4 cameras: %d frames, %d association errors, %d drops found", len(tk.camera),
             errors(a, tk), sum(s.n_dropped for s in a.cameras.values()))


@pytest.mark.long
def test_zero_errors_over_1e6_strobes():
    tk = synth.make_take(1_000_000, rate_hz=200.0, cameras=4, seed=101, drop_rate=0.01, arrival_jitter_us=5000.0)
    a = run(tk)
    check_clean_take(tk, a)
    log.info("1e6 strobes × 4 cameras: %d frames, %d association errors", len(tk.camera), errors(a, tk))


def test_every_fault_is_detected_and_attributed():
    cams = [
        CameraSpec("clean"),
        CameraSpec("slipper", slips=((2500, 2),)),
        CameraSpec("freerun", free_run_hz=200.0, drift_ppm=-40.0),   # nominal rate, ignores the trigger
        CameraSpec("other", free_run_hz=150.0),                     # another rate
        CameraSpec("doubler", duplicate_rate=0.02),
        CameraSpec("laggard", late_rate=0.02),
    ]
    tk = synth.make_take(6_000, cameras=cams, seed=11, board_drift_ppm=60.0)
    a = run(tk)
    assert errors(a, tk) == 0
    S = a.cameras
    assert {n: s.status for n, s in S.items()} == {
        "clean": "locked", "slipper": "locked", "freerun": "free_running", "other": "other_rate",
        "doubler": "locked", "laggard": "locked"}
    assert S["slipper"].slips == [(2500 if 2500 not in tk.dropped["slipper"] else
                                   int(min(s for s in range(2500, 6000) if s not in tk.dropped["slipper"])), 2)]
    assert [n for n, s in S.items() if s.slips] == ["slipper"]
    assert S["freerun"].arrival_drift_ppm == pytest.approx(100.0, abs=5.0)
    assert S["other"].frame_rate_hz == pytest.approx(150.0, rel=1e-3)
    for n in ("freerun", "other"):
        m = tk.camera == n
        assert np.all(a.strobe_seq[m] == -1) and np.all(a.flags[m] == UNEXPECTED) and np.all(a.confidence[m] == 0)
    assert [n for n, s in S.items() if s.n_unexpected] == ["freerun", "other"]
    assert [n for n, s in S.items() if s.n_duplicate] == ["doubler"]
    assert [n for n, s in S.items() if s.n_late] == ["laggard"]
    dup = (a.flags & DUPLICATE) > 0
    assert np.array_equal(dup, tk.is_dup)
    late = (a.flags & LATE) > 0
    assert np.array_equal(late, tk.is_late)
    for n in ("clean", "slipper", "doubler", "laggard"):
        assert np.array_equal(S[n].dropped, tk.dropped[n])
        assert S[n].n_seq_mismatch == 0


@pytest.mark.parametrize("seed", [1, 2])
@pytest.mark.parametrize("k", [1, -1])
@pytest.mark.parametrize("cam", [0, 1, 2])
@pytest.mark.parametrize("pos", [3, 40, 64, 65, 700, 1497, 1499])
def test_one_frame_slip_is_always_caught(pos, cam, k, seed):
    names = ["c0", "c1", "c2"]
    cams = [CameraSpec(n, slips=((pos, k),) if i == cam else ()) for i, n in enumerate(names)]
    tk = synth.make_take(1_500, cameras=cams, seed=1000 * seed + 10 * pos + cam)
    a = run(tk)
    assert errors(a, tk) == 0
    victim = names[cam]
    dropped = set(tk.dropped[victim].tolist())
    after = [s for s in range(pos, 1_500) if s not in dropped]
    before = [s for s in range(0, pos) if s not in dropped]
    for n in names:
        if n != victim:
            assert a.cameras[n].slips == []
    if not after:
        pytest.skip("every frame after the slip was dropped: nothing to see")
    if len(before) < SyncParams().slip_confirm:
        pytest.skip("fewer than slip_confirm frames before the slip: reported as SEQ_MISMATCH instead")
    assert a.cameras[victim].slips == [(after[0], k)]
    m = (tk.camera == victim) & (a.strobe_seq == after[0])
    assert np.all(a.flags[m] & SLIP)


def test_camera_reboot_mid_take_is_relocked_without_loss():
    """Device clock and counter restart at strobe 3000: the lock is lost and found again, no frame lost."""
    tk = synth.make_take(6_000, cameras=[CameraSpec("steady"), CameraSpec("reboots", reset_at=3000)], seed=17)
    a = run(tk)
    assert errors(a, tk) == 0
    s = a.cameras["reboots"]
    first_after = min(x for x in range(3000, 6000) if x not in set(tk.dropped["reboots"].tolist()))
    assert [seq for seq, _ in s.slips] == [first_after]      # the counter restart is reported where it happened
    assert np.array_equal(s.dropped, tk.dropped["reboots"]) and s.n_unexpected == 0
    assert a.cameras["steady"].slips == []


def test_duplicates_are_flagged_on_the_copy_and_lose_confidence():
    tk = synth.make_take(5_000, cameras=[CameraSpec("d", duplicate_rate=0.05, late_rate=0.01)], seed=12)
    a = run(tk)
    assert errors(a, tk) == 0
    dup = (a.flags & DUPLICATE) > 0
    assert np.array_equal(dup, tk.is_dup)
    assert np.all(a.confidence[dup] <= 0.5)
    assert np.all(a.confidence[~dup] > 0.9)
    assert a.cameras["d"].n_duplicate == tk.is_dup.sum()
    assert np.array_equal(a.cameras["d"].dropped, tk.dropped["d"])


def test_corrupt_stamps_are_never_confidently_wrong():
    tk = synth.make_take(8_000, cameras=[CameraSpec("o", outlier_rate=0.01), CameraSpec("p")], seed=13)
    a = run(tk)
    assert errors(a, tk) == 0                                  # every sound frame is right
    bad = tk.is_outlier
    wrong = bad & (a.strobe_seq >= 0) & (a.confidence >= 0.5)
    assert wrong.sum() == 0
    flagged = a.flags[bad]
    assert np.all(flagged & (UNEXPECTED | DUPLICATE | SEQ_MISMATCH | LATE))
    assert a.cameras["o"].slips == [] and a.cameras["p"].n_unexpected == 0


def test_strobes_lost_by_the_board_are_filled_in():
    tk = synth.make_take(5_000, cameras=2, seed=14)
    keep = np.ones(len(tk.strobe_seq), bool)
    keep[[100, 101, 2000, 3333]] = False
    clock = fit_board_clock(tk.pings)
    a = associate(tk.strobe_seq[keep], tk.strobe_t_board_us[keep], tk.camera, tk.frame_seq, tk.t_device,
                  tk.t_host_ns, clock=clock)
    assert errors(a, tk) == 0
    on_lost = np.isin(tk.true_strobe, [100, 101, 2000, 3333])
    assert np.array_equal((a.flags & STROBE_MISSING) > 0, on_lost)
    assert np.all(a.confidence[on_lost] < a.confidence[~on_lost].min())


def test_late_joiner_and_silent_camera():
    cams = [CameraSpec("early"), CameraSpec("late_joiner", start_index=1200)]
    tk = synth.make_take(4_000, cameras=cams, seed=15)
    a = run(tk, cameras=["early", "late_joiner", "ghost"])
    assert errors(a, tk) == 0
    assert a.cameras["ghost"].status == "no_frames"
    lj = a.cameras["late_joiner"]
    assert lj.status == "locked" and lj.first_seq >= 1200
    assert np.array_equal(lj.dropped, tk.dropped["late_joiner"][tk.dropped["late_joiner"] > lj.first_seq])


def test_types_in_and_errors_out():
    tk = synth.make_take(2_000, cameras=2, seed=16)
    clock = fit_board_clock(tk.pings)
    strobes = [Strobe(int(s), int(t)) for s, t in zip(tk.strobe_seq, tk.strobe_t_board_us)]
    frames = [Frame(c, int(s), int(d), int(h)) for c, s, d, h in zip(tk.camera, tk.frame_seq, tk.t_device,
                                                                    tk.t_host_ns)]
    a = associate_frames(strobes, frames, clock=clock)
    assert errors(a, tk) == 0
    assert a.t_board_us.shape == a.residual_us.shape == (len(frames),)
    assert np.all((a.confidence >= 0) & (a.confidence <= 1))
    with pytest.raises(SyncError, match="one length"):
        associate(tk.strobe_seq, tk.strobe_t_board_us, tk.camera, tk.frame_seq[:-1], tk.t_device, tk.t_host_ns)
    with pytest.raises(SyncError, match="ClockFit"):
        associate(tk.strobe_seq, tk.strobe_t_board_us, tk.camera, tk.frame_seq, tk.t_device, tk.t_host_ns,
                  clock="now")
    with pytest.raises(SyncError, match="2 strobes"):
        associate(tk.strobe_seq[:1], tk.strobe_t_board_us[:1], tk.camera, tk.frame_seq, tk.t_device, tk.t_host_ns)
    assert flag_names(LATE | DUPLICATE) == ["late", "duplicate"]
