"""`record --help` and `sync-test --help` document every key of the simulated rig's spec."""

from __future__ import annotations

import re

import pytest

from host_sdk.cli.main import main
from hw_mocks.rig import RigSpecError, parse_rig_spec


def spec_keys() -> list[str]:
    """The keys the simulated rig accepts, from its own error for one it does not."""
    with pytest.raises(RigSpecError) as err:
        parse_rig_spec("sim:no_such_key=1")
    return re.findall(r"(\w+)=[,;]", str(err.value).partition("got")[0])


@pytest.mark.parametrize("command", ["record", "sync-test"])
def test_help_names_every_rig_spec_key(command, capsys):
    keys = spec_keys()
    assert {"cameras", "rate", "seed", "scene"} <= set(keys)
    with pytest.raises(SystemExit) as done:
        main([command, "--help"])
    assert done.value.code == 0
    out = capsys.readouterr().out
    for key in keys:
        assert re.search(rf"^\s+{key}=", out, re.M), f"{command} --help does not document {key}="
    assert "walk" in out and "wand" in out
