"""The CLI tells a user's error (one line, exit 1) from a bug in mocap-rig (its traceback, exit 70)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from host_sdk.cli import take as take_cmd
from host_sdk.cli.main import EXIT_BUG, EXIT_USER_ERROR, is_user_error, main
from host_sdk.errors import MocapRigError, UsageError
from host_sdk.io.take import TakeError


def test_a_programming_error_inside_a_command_shows_its_traceback(tmp_path, capsys, monkeypatch):
    def buggy_open(path):
        return {"path": path}["pth"]  # a typo: KeyError, nobody's input was wrong

    monkeypatch.setattr(take_cmd.Take, "open", staticmethod(buggy_open))
    assert main(["take", "info", str(tmp_path / "x.take")]) == EXIT_BUG
    err = capsys.readouterr().err
    assert err.startswith("Traceback (most recent call last):")
    assert "in buggy_open" in err and "KeyError: 'pth'" in err
    assert err.rstrip().splitlines()[-1] == ("mocap-rig: internal error (KeyError): this is a bug in mocap-rig, not in "
                                             "your input; please report it with the traceback above")


def test_a_plain_value_error_is_a_bug_too(capsys, monkeypatch):
    monkeypatch.setattr(take_cmd.Take, "open", staticmethod(lambda path: int("not a number")))
    assert main(["take", "info", "x.take"]) == EXIT_BUG
    err = capsys.readouterr().err
    assert "Traceback" in err and "ValueError: invalid literal for int()" in err


@pytest.mark.parametrize("content, message", [
    (b"not a take at all, just some bytes" * 4, "not a mocap-rig take"),
    (b"", "is an empty file: nothing was recorded"),
])
def test_a_bad_file_still_gives_one_line(tmp_path, capsys, content, message):
    path = tmp_path / "bad.take"
    path.write_bytes(content)
    assert main(["take", "info", str(path)]) == EXIT_USER_ERROR
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_a_file_without_permission_gives_one_line(capsys, monkeypatch):
    def denied(path):
        raise PermissionError(13, "Permission denied", str(path))  # what open() raises on a file not ours

    monkeypatch.setattr(take_cmd.Take, "open", staticmethod(denied))
    assert main(["take", "info", "/srv/takes/locked.take"]) == EXIT_USER_ERROR
    assert capsys.readouterr().err == "mocap-rig: error: [Errno 13] Permission denied: '/srv/takes/locked.take'\n"


def test_which_errors_are_the_users():
    assert is_user_error(TakeError("x")) and is_user_error(UsageError("x"))
    assert is_user_error(FileNotFoundError(2, "No such file", "a")) and is_user_error(PermissionError(13, "denied"))
    assert is_user_error(OSError(28, "No space left on device"))
    assert not is_user_error(ValueError("x")) and not is_user_error(KeyError("x"))
    assert not is_user_error(OSError(9, "Bad file descriptor"))  # EBADF: ours, not the user's
    assert issubclass(TakeError, MocapRigError)


def test_the_installed_command_shows_no_traceback_for_a_missing_file(tmp_path):
    r = subprocess.run([sys.executable, "-m", "host_sdk.cli.main", "take", "info", str(tmp_path / "none.take")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == EXIT_USER_ERROR and r.stdout == ""
    assert r.stderr.startswith("mocap-rig: error: ") and len(r.stderr.strip().splitlines()) == 1
