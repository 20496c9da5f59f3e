"""Issue 17 row 8: a fault spec's values are range-checked where they are parsed, so `record
--fault freerun:cam=0,hz=-1` is one line before the rig starts, not a dead camera thread."""

import re

import pytest

from host_sdk.cli.main import main
from hw_mocks.rig import RigSpecError, parse_fault


@pytest.mark.parametrize("spec, match", [
    ("freerun:cam=0,hz=-1", "hz=-1 must be above 0"),
    ("freerun:cam=0,hz=0", "hz=0 must be above 0"),
    ("drop:cam=0,rate=2", "rate=2 must be at least 0 and at most 1"),
    ("drop:cam=0,rate=-1", "rate=-1 must be"),
    ("drop:cam=0,rate=nan", "rate=nan must be"),
    ("delay:cam=0,us=-1e9", "us=-1e+09 must be at least 0"),
    ("host-latency:ms=-1", "ms=-1 must be at least 0"),
    ("drop:cam=-1,rate=0.1", "cam=-1 must be at least 0"),
])
def test_out_of_range_fault_values_are_refused(spec, match):
    with pytest.raises(RigSpecError, match=re.escape(match)):
        parse_fault(spec)


@pytest.mark.parametrize("spec", ["drop:cam=0,rate=0", "drop:cam=0,rate=1", "delay:cam=0,us=0",
                                  "slip:cam=0,frames=-1", "camera-drift:ppm=-2500"])
def test_the_edges_are_accepted(spec):
    assert parse_fault(spec).kind == spec.split(":")[0]


def test_record_refuses_before_any_take(tmp_path, capsys):
    out = tmp_path / "t.take"
    assert main(["record", "--rig", "sim:cameras=2,rate=60", "--seconds", "0.5", "--fault", "freerun:cam=0,hz=-1",
                 "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("mocap-rig: error:") and "\n" not in err and "hz=-1 must be above 0" in err, err
    assert not out.exists()
