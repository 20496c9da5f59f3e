"""The top-level help shows the calibration chain, and every command in it is one the CLI takes
as written (parsed by the real parser, so a renamed option breaks this test, not a user)."""

from __future__ import annotations

import shlex

import pytest

from host_sdk.cli.main import build_parser, main


def chain_commands(text: str) -> list[list[str]]:
    lines, out = text.replace("\\\n", " ").splitlines(), []
    for line in lines:
        if line.lstrip().startswith("mocap-rig "):
            out.append(shlex.split(line)[1:])
    return out


def test_top_level_help_shows_the_calibration_chain_and_each_step_parses(capsys):
    with pytest.raises(SystemExit) as done:
        main(["--help"])
    assert done.value.code == 0
    text = capsys.readouterr().out
    steps = chain_commands(text)
    assert [s[0] if s[0] not in ("calibrate", "sim") else " ".join(s[:2]) for s in steps] == [
        "record", "sim intrinsics", "calibrate wand", "calibrate ground", "record", "process"]
    assert "scene=wand" in " ".join(steps[0]) and "--detect" in steps[0]
    parser = build_parser()
    for step in steps:
        args = parser.parse_args(step)  # exits (a test failure) on an option the command does not take
        assert callable(args.func)
    takes = {s[s.index("--out") + 1] for s in steps if s[0] == "record"}
    assert "wand.take" in takes and "walk.take" in takes
    assert steps[2][steps[2].index("--take") + 1] == "wand.take"  # the wand is calibrated from the wand take


def test_calibrate_intrinsics_live_is_not_offered_for_the_simulated_cameras(capsys):
    assert main(["calibrate", "intrinsics", "--live", "sim://cam0", "--pattern", "chessboard:9x6:0.025"]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "film no calibration board" in err and "mocap-rig sim intrinsics" in err
    with pytest.raises(SystemExit):
        main(["calibrate", "intrinsics", "--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    assert "sim://NAME" not in help_text and "`mocap-rig sim intrinsics` writes theirs" in help_text
