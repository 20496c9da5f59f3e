"""Issue 17 row 9: a take whose checksums are valid but whose EVENT lacks `kind`, or whose JSON is
nested 5000 deep, is reported as a malformed record at its offset, never a KeyError or RecursionError."""

import pytest

from host_sdk.cli.main import main
from host_sdk.io.take import EVENT, RIG, Take, TakeError, TakeWriter


@pytest.mark.parametrize("kind, payload", [
    (EVENT, b'{"camera": "cam0", "strobe_seq": 3}'),
    (EVENT, b'{"kind": 5}'),
    (EVENT, b"[" * 5000 + b"]" * 5000),
    (RIG, b'{"rig": ' + b"[" * 5000 + b"]" * 5000 + b'}'),
])
def test_a_malformed_record_is_one_clear_error(tmp_path, capsys, kind, payload):
    path = tmp_path / "t.take"
    w = TakeWriter(path, rig={"board": "sim://"}, cameras=["cam0"])
    w._w.append(kind, payload)  # the record layer's CRC is valid: only the contents are wrong
    w.close()
    with pytest.raises(TakeError, match="record at byte .* is malformed"):
        Take.open(path)
    assert main(["take", "info", str(path)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("mocap-rig: error:") and "\n" not in err and "Traceback" not in err, err
