"""`mocap-rig sync-test` on the simulated rig: an in-sync rig passes, every fault fails by name."""

import json
import multiprocessing
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest

from firmware_proto import timecode as TC
from host_sdk.board import TriggerBoard
from host_sdk.board.transports import SerialTransport
from host_sdk.cli.main import main
from hw_mocks.board import MockTriggerBoard
from hw_mocks.clock import SimClock
from sync.clock import fit_board_clock
from sync.report import CameraRecord, analyze

CLI = [shutil.which("mocap-rig")] if shutil.which("mocap-rig") else [sys.executable, "-m", "host_sdk.cli.main"]


def sync_test(capsys, *args):
    code = main(["sync-test", "--rig", "sim", "--json", *args])
    out = json.loads(capsys.readouterr().out)
    assert (code == 0) == (out["verdict"] == "PASS")
    return out


def cams(report):
    return {c["name"]: c for c in report["cameras"]}


def test_headline_run_passes_in_sync(tmp_path):
    plot = tmp_path / "sync.png"
    t0 = time.monotonic()
    r = subprocess.run([*CLI, "sync-test", "--rig", "sim", "--cameras", "8", "--rate", "240", "--seconds", "10",
                        "--json", "--plot", str(plot)], capture_output=True, text=True, timeout=300)
    elapsed = time.monotonic() - t0
    out = json.loads(r.stdout)
    assert r.returncode == 0, out["reasons"]
    assert out["verdict"] == "PASS" and out["reasons"] == []
    assert len(out["cameras"]) == 8
    for c in out["cameras"]:
        assert c["verdict"] == "PASS"
        assert c["received"] == 2400 and c["dropped"] == 0 and c["duplicated"] == 0
        assert abs(c["skew_us"]) <= 10
        assert c["timecode_mismatches"] == 0 and c["timecode_read"] > 2000
    assert plot.stat().st_size > 10_000
    clock = out["board_clock"]  # the offset figure with its meaning: symmetric error and asymmetry bound
    assert 0 < clock["offset_uncertainty_us"] <= clock["offset_asymmetry_bound_us"] and "asymmetry" in clock["meaning"]
    print(f"sync-test 8 cameras x 240 Hz x 10 s took {elapsed:.1f} s")


@pytest.mark.parametrize("fault, cam", [("drop:cam=2,rate=0.05", "cam2"), ("slip:cam=3,frames=1", "cam3"),
                                        ("slip:cam=0,frames=-1", "cam0"), ("freerun:cam=1,hz=237", "cam1")])
def test_camera_faults_fail_naming_the_camera(capsys, fault, cam):
    out = sync_test(capsys, "--cameras", "4", "--seconds", "3", "--fault", fault)
    assert out["verdict"] == "FAIL"
    by = cams(out)
    assert by[cam]["verdict"] == "FAIL"
    assert [n for n, c in by.items() if c["verdict"] != "PASS"] == [cam]
    assert any(reason.startswith(cam + ":") for reason in out["reasons"])
    kind = fault.split(":")[0]
    if kind == "drop":
        assert 0.03 * 720 < by[cam]["dropped"] < 0.08 * 720
    elif kind == "slip":
        k = int(fault.split("frames=")[1])
        assert [s[1] for s in by[cam]["slips"]] == [k]
    elif kind == "freerun":
        assert by[cam]["status"] in ("free_running", "other_rate")


def test_extra_trigger_delay_is_measured(capsys):
    out = sync_test(capsys, "--cameras", "5", "--seconds", "3", "--fault", "delay:cam=4,us=200")
    by = cams(out)
    assert abs(by["cam4"]["skew_us"] - 200) <= 10
    assert by["cam4"]["verdict"] == "FAIL"
    assert all(abs(by[f"cam{i}"]["skew_us"]) <= 10 and by[f"cam{i}"]["verdict"] == "PASS" for i in range(4))


def test_host_latency_spike_is_reported(capsys):
    out = sync_test(capsys, "--cameras", "3", "--seconds", "3", "--fault", "host-latency:ms=60")
    assert out["verdict"] == "FAIL"
    assert out["host_latency_ms_max"] > 55
    assert any("host latency" in r for r in out["reasons"])
    assert all(c["verdict"] == "PASS" for c in out["cameras"])  # late is not out of sync


def test_board_drift_is_reported_with_its_standard_error(capsys):
    # 4 s of pings on a loaded host may read 500 ppm as 488: the report says how sure it is, and
    # the estimate is judged against the truth by that figure (a bias would stand out of it)
    out = sync_test(capsys, "--cameras", "2", "--seconds", "4", "--fault", "board-drift:ppm=500")
    assert out["verdict"] == "FAIL"
    sigma = out["board_drift_sigma_ppm"]
    assert 0 < sigma < 25   # sure that the board is beyond the ±100 ppm limit
    assert abs(out["board_drift_ppm"] - 500) <= 4 * sigma
    said = [r for r in out["reasons"] if r.startswith("board clock drifts")]
    assert len(said) == 1 and f"± {sigma:.1f} ppm" in said[0]


def test_bad_fault_spec_is_one_line(capsys):
    assert main(["sync-test", "--rig", "sim", "--fault", "drop:cam=9,rate=0.1", "--cameras", "2"]) == 1
    err = capsys.readouterr().err
    assert "camera 9" in err and "Traceback" not in err


def _strobes_and_pongs(n: int):
    """n strobes at 240 Hz and 50 pings of a board that runs true against the host."""
    strobes = np.stack([np.arange(n), 1_000_000 + np.arange(n) * 4167], axis=1)
    pongs = [(i * 10_000_000, i * 10_000_000 + 200_000, 1_000_000 + i * 10_000 + 100, 1_000_000 + i * 10_000 + 100)
             for i in range(50)]
    return strobes, pongs


def test_software_synced_camera_is_never_a_hardware_pass():
    rng = np.random.default_rng(1)
    n = 600
    strobes, pongs = _strobes_and_pongs(n)
    t_dev = strobes[:, 1] + 500 + rng.integers(-2, 3, n)
    rec = CameraRecord("uvc0", False, np.arange(n), t_dev, (t_dev - 1_000_000 + 3000) * 1000, np.full(n, -1),
                       np.zeros(n, bool), np.full(n, np.nan), np.full(n, np.nan))
    report = analyze(strobes, pongs, [rec], rate_hz=240, expected=n)
    assert report.cameras[0].verdict == "SOFTWARE"
    assert report.verdict == "FAIL"


def _serve_board(conn, ppm, link_jitter_us, seed):
    # A board is its own device: serve it from another process, so the host's threads and the
    # board's do not share one interpreter lock (which would add one-sided latency).
    with MockTriggerBoard(ppm=ppm, link_jitter_us=link_jitter_us, seed=seed) as mock:
        conn.send((mock.open_pty(), mock.clock.epoch_host_ns, mock.clock.start_us))
        conn.recv()


def test_board_offset_p99_under_usb_jitter():
    # The pty's real latency plus up to 1 ms of simulated USB latency each way, board 30 ppm fast.
    # 15 s of pings at random 1-3 ms gaps (~3500 pings): the drift's error falls with the window
    # length times the square root of the ping count, and 1 ms of uniform jitter each way leaves
    # ~1 ppm rms over 15 s of 2-8 ms pings (6 ppm over 5 s), ~0.9 ppm at 1-3 ms; random gaps keep
    # the pings from locking onto the phase of any periodic wake-up on either side.
    ctx = multiprocessing.get_context("spawn")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_serve_board, args=(child, 30.0, 1000.0, 3), daemon=True)
    proc.start()
    gaps = np.random.default_rng(3).uniform(0.001, 0.003, 100_000)
    try:
        path, epoch_ns, start_us = parent.recv()
        truth_clock = SimClock(ppm=30.0, start_us=start_us)
        truth_clock.epoch_host_ns = epoch_ns  # CLOCK_MONOTONIC is one clock for every process
        board = TriggerBoard(SerialTransport(path))
        pongs = []
        t_end = time.monotonic() + 15
        while time.monotonic() < t_end:
            pongs.append(board.ping())
            time.sleep(gaps[len(pongs) % len(gaps)])
        board.close()
    finally:
        parent.send("stop")
        proc.join(timeout=10)
    fit = fit_board_clock(pongs)
    hosts = np.linspace(pongs[0].host_send_ns, pongs[-1].host_recv_ns, 2000).astype(np.int64)
    truth = np.array([truth_clock.board_ns_at(int(h)) / 1e3 for h in hosts])
    err = np.asarray(fit.host_to_board_us(hosts)) - truth
    p99 = float(np.percentile(np.abs(err), 99))
    # The one-way delays, known here from the truth clock: their 1% points each way.
    fwd = [p.board_rx_us - truth_clock.board_ns_at(p.host_send_ns) / 1e3 for p in pongs]
    back = [truth_clock.board_ns_at(p.host_recv_ns) / 1e3 - p.board_tx_us for p in pongs]
    f1, b1 = np.percentile(fwd, 1), np.percentile(back, 1)
    centre = float(np.mean(err))   # the error at the window's centre (err is linear in time)
    print(f"board->host offset error p99 {p99:.1f} µs (centre {centre:+.1f}), drift {fit.drift_ppm - 30:+.2f} ppm "
          f"off, over {len(pongs)} pings; 1% one-way delays {f1:.0f} µs out, {b1:.0f} µs back, half their "
          f"difference {(f1 - b1) / 2:+.1f} µs")
    # A single ping's offset is off by up to half its round trip (~1 ms here); the fit must do
    # far better.  But no two-way method can see a difference between the directions' delays,
    # and on this pty the reply path is slower than the request path at every quantile (by
    # 10-40 µs: thread wake-ups and Python work differ), which biases the offset by half of
    # that: 28 runs measured p99 10-28 µs (median 17, the centre 4-19 µs off), so 10 µs is
    # test_sync_clock's target (a symmetric latency model), not this one's.  What the fit can
    # do it does: in those runs the centre's error was half the 1% delays' difference to within
    # 2 µs, and the drift, immune to a fixed asymmetry, was within 1.6 ppm.
    assert abs(centre - (f1 - b1) / 2) <= 5
    assert p99 <= 100
    assert abs(fit.drift_ppm - 30) < 5


def test_frames_the_host_shed_are_its_load_not_the_cameras_drops():
    # 600 strobes; the camera exposed on every one, but the host's grab ring shed 120 of its
    # frames (a loaded host) and it lost 3 itself: the report says which is which
    rng = np.random.default_rng(2)
    n = 600
    strobes, pongs = _strobes_and_pongs(n)
    keep = np.ones(n, bool)
    keep[rng.choice(n - 1, 122, replace=False)] = False
    keep[-1] = False   # and the last frame had not come when the run ended
    seq = np.arange(n)[keep]
    t_dev = strobes[keep, 1] + 500 + rng.integers(-2, 3, len(seq))
    code = seq % TC.CODE_MOD
    rec = CameraRecord("cam0", True, seq, t_dev, (t_dev - 1_000_000 + 3000) * 1000, code, np.ones(len(seq), bool),
                       np.full(len(seq), np.nan), np.full(len(seq), np.nan), shed_by_host=120, timing="late")
    v = analyze(strobes, pongs, [rec], rate_hz=240, expected=n).cameras[0]
    assert v.status == "locked" and v.dropped == 123 and v.shed_by_host == 120 and v.timing == "late"
    unread = n - 1 - int(seq.max())   # the strobes after its last frame that came
    assert v.unread == unread
    assert v.reasons[0].startswith(f"the host fell behind (timing late): of 600 frames it shed 120 and had not "
                                   f"read {unread} when")
    assert v.reasons[1:] == [f"dropped {3 - unread} of 600 frames ({100 * (3 - unread) / 600:.2f} %)"]
