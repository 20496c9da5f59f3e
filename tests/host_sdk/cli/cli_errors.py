"""Shared by the CLI tests: a user error is one line on stderr and exit code 1."""

from host_sdk.cli.main import main


def assert_one_line_error(capsys, argv, match) -> str:
    assert main(argv) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("mocap-rig: error:") and "\n" not in err and "Traceback" not in err, err
    assert match in err, err
    return err

