"""The mocap-rig CLI as a user runs it: a real subprocess, real output."""

import json
import os
import shutil
import signal
import subprocess
import sys

import pytest
import serial

from firmware_proto import protocol as P

CLI = [shutil.which("mocap-rig") or sys.executable, *([] if shutil.which("mocap-rig") else ["-m", "host_sdk.cli.main"])]


def run(*args, timeout=60):
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=timeout)


def test_strobe_5000_at_1khz_json():
    r = run("board", "strobe", "--board", "sim://", "--rate", "1000", "--count", "5000", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["requested"] == 5000
    assert out["received"] == 5000
    assert out["lost"] == 0
    assert out["contiguous"] is True
    assert out["period_us"]["requested"] == 1000.0
    # The mock board's default clock has no jitter: intervals are the period to the µs rounding.
    assert out["period_us"]["worst_abs_error"] <= 1.0
    assert abs(out["period_us"]["mean_error"]) < 0.01


def test_info_status_ping_json():
    info = json.loads(run("board", "info", "--board", "sim://", "--json").stdout)
    assert info["protocol"] == [P.PROTOCOL_MAJOR, P.PROTOCOL_MINOR]
    status = json.loads(run("board", "status", "--board", "sim://", "--json").stdout)
    assert status["state"] == "IDLE" and status["configured"] is False
    ping = json.loads(run("board", "ping", "--board", "sim://", "--count", "5", "--json").stdout)
    assert ping["count"] == 5 and 0 < ping["rtt_us"]["min"] <= ping["rtt_us"]["max"]
    clock = ping["clock"]  # the offset figure says what it is good for
    assert clock["pings"] == 5 and clock["offset_asymmetry_bound_us"] <= ping["rtt_us"]["min"] / 2 + 1
    assert "asymmetry" in clock["meaning"] and "LED timecode" in clock["meaning"]


def test_devices_json():
    r = run("devices", "--json")
    assert r.returncode == 0, r.stderr
    assert isinstance(json.loads(r.stdout)["boards"], list)


@pytest.mark.parametrize("args, needle", [
    (["board", "info", "--board", "bogus://x"], "unknown board URL"),
    (["board", "info", "--board", "/dev/nonexistent-tty"], "cannot open serial port"),
    (["board", "strobe", "--board", "sim://", "--rate", "-5", "--count", "10"], "--rate -5: below the board's"),
    (["board", "strobe", "--board", "sim://", "--rate", "1000", "--count", "10", "--pulse-us", "5000"], "pulse"),
])
def test_user_errors_are_one_line_without_traceback(args, needle):
    r = run(*args)
    assert r.returncode == 1
    assert "Traceback" not in r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("mocap-rig: error:")]
    assert len(lines) == 1 and needle in lines[0], r.stderr


def test_sim_board_serves_a_serial_port_for_any_program(tmp_path):
    link = tmp_path / "ttyMOCAP"
    proc = subprocess.Popen([*CLI, "sim", "board", "--link", str(link)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/pts/") and os.path.realpath(link) == path
        # Another program talks to it as to any serial device: plain pyserial and the codec.
        with serial.Serial(str(link), timeout=2) as port:
            port.write(P.make("HELLO", 5, major=P.PROTOCOL_MAJOR, minor=P.PROTOCOL_MINOR))
            dec = P.Decoder()
            msgs = []
            while not msgs:
                chunk = port.read(1)
                assert chunk, "no answer from the mock board"
                msgs = dec.feed(chunk + port.read(port.in_waiting))
        assert msgs[0].name == "INFO" and msgs[0].req == 5
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=5)
    assert proc.returncode == 0
    assert not link.exists(), "the symlink is removed when the board stops"


def test_sim_intrinsics_are_the_simulated_lenses_without_poses(tmp_path):
    import numpy as np

    from host_sdk.io.calibfile import load_calibration
    from hw_mocks.scene import ring_layout

    from host_sdk.cli.main import main

    out = tmp_path / "intrinsics.toml"
    assert main(["sim", "intrinsics", "--rig", "sim:cameras=3,seed=2", "--out", str(out)]) == 0
    cal = load_calibration(out)
    truth = ring_layout(3, seed=2)
    assert sorted(cal.cameras) == [c.name for c in truth] and cal.method == "factory"
    for c in truth:
        got = cal.cameras[c.name]
        np.testing.assert_array_equal(got.K, c.K)
        np.testing.assert_array_equal(got.dist, c.dist)
        assert got.size == c.size
        np.testing.assert_array_equal(got.R, np.eye(3))  # poses come from the wand, not from here
        np.testing.assert_array_equal(got.t, np.zeros(3))
