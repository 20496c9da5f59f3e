"""Issue 17 rows 3 and 3b: every strobe timing is checked against what the board can do before
any work, in the words the user typed, and no take is left behind."""

import pytest

from cli_errors import assert_one_line_error
from firmware_proto import core as fw_core
from host_sdk.board.limits import MAX_COUNT, MIN_RATE_HZ


def test_the_limits_are_the_firmware_and_wire_ones():
    assert MIN_RATE_HZ == pytest.approx(1e9 / (2 ** 32 - 1)) and MAX_COUNT == 2 ** 32 - 1
    # the slowest rate the host lets through is one the firmware accepts, and round-trips a u32 period
    assert round(1e9 / MIN_RATE_HZ) <= 2 ** 32 - 1 and round(1e9 / MIN_RATE_HZ) >= fw_core.MIN_PERIOD_NS


@pytest.mark.parametrize("argv, match", [
    (["board", "strobe", "--rate", "0.2", "--count", "1"], "--rate 0.2: below the board's 0.233 Hz minimum"),
    (["board", "strobe", "--rate", "1e6", "--count", "1"], "--rate 1e+06: above the board's 50000 Hz maximum"),
    (["board", "strobe", "--rate", "100", "--count", "8589934592"], "--count 8589934592: the board runs 1 to"),
    (["board", "strobe", "--rate", "100", "--count", "0"], "--count 0: the board runs 1 to"),
    (["board", "strobe", "--rate", "100", "--count", "1", "--pulse-us", "-5"], "--pulse-us -5: a pulse must be"),
    (["board", "strobe", "--rate", "100", "--count", "1", "--pulse-us", "1e12"], "--pulse-us 1e+12: a pulse must"),
    (["record", "--rig", "sim:cameras=2,rate=60", "--rate", "0.2", "--seconds", "1", "--out", "{d}/t.take"],
     "--rate 0.2: below the board's"),
    (["record", "--rig", "sim:cameras=2,rate=60", "--rate", "1e-300", "--seconds", "1", "--out", "{d}/t.take"],
     "--rate 1e-300: below the board's"),
    (["record", "--rig", "sim:cameras=2,rate=60", "--seconds", "1e12", "--out", "{d}/t.take"],
     "--seconds 1e+12 at 60 Hz: strobes 60000000000000"),
    (["sync-test", "--rig", "sim", "--rate", "0.2", "--seconds", "5"], "--rate 0.2: below the board's"),
    (["sync-test", "--rig", "sim", "--seconds", "1e9"], "--seconds 1e+09 at"),
])
def test_strobe_timing_is_checked_first(tmp_path, capsys, argv, match):
    assert_one_line_error(capsys, [a.format(d=tmp_path) for a in argv], match)
    assert not (tmp_path / "t.take").exists()
