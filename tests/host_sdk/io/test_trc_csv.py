"""TRC (OpenSim's layout) and CSV: round trips, the layout OpenSim's reader checks, damage."""

import numpy as np
import pytest

from host_sdk.io.csv import CsvError, read_csv, write_csv
from host_sdk.io.trc import TrcError, read_trc, write_trc
from host_sdk.markers import Markers3D


def _markers(F=40):
    rng = np.random.default_rng(11)
    labels = ["LFHD", "R.ASIS", "L ANK", "SACR"]                  # a dot and a space, as labs name them
    xyz = rng.uniform(-1.5, 1.5, (F, len(labels), 3))
    xyz[3:7, 0] = np.nan
    xyz[:, 3][-5:] = np.nan                                       # the last marker missing at the end of rows
    residual = rng.uniform(0, 2e-3, (F, len(labels)))
    residual[np.isnan(xyz[..., 0])] = np.nan
    cameras = rng.integers(0, 2**20, (F, len(labels))).astype(np.uint64)
    filled = np.zeros((F, len(labels)), bool)
    filled[10:12, 2] = True
    return Markers3D(labels, xyz, 120.0, 1000, residual, cameras, filled)


def test_trc_round_trip_and_opensim_reads_it(tmp_path):
    import opensim

    m = _markers()
    write_trc(tmp_path / "a.trc", m)
    lines = (tmp_path / "a.trc").read_text().split("\n")
    assert lines[2].split("\t")[4] == "mm" and lines[5] == ""
    assert lines[6].split("\t")[:2] == ["1001", f"{1000 / 120:.10g}"]    # 1-based frame, time from frame 0
    back = read_trc(tmp_path / "a.trc")
    assert back.labels == m.labels and back.rate_hz == 120.0 and back.first_frame == 1000
    np.testing.assert_array_equal(back.visible(), m.visible())
    np.testing.assert_allclose(back.xyz[m.visible()], m.xyz[m.visible()], atol=1e-9)
    # OpenSim's TRCFileAdapter: its header checks, the labels (a dot, a space), times, gaps as NaN,
    # a marker missing at the end of a row.
    table = opensim.TimeSeriesTableVec3(str(tmp_path / "a.trc"))
    assert (table.getNumRows(), table.getNumColumns()) == (40, 4)
    assert list(table.getColumnLabels()) == m.labels
    assert table.getTableMetaDataAsString("Units") == "mm"
    np.testing.assert_allclose(np.array(table.getIndependentColumn()), (1000 + np.arange(40)) / 120, rtol=1e-9)
    got = np.array([[[table.getRowAtIndex(i)[j][k] for k in range(3)] for j in range(4)] for i in range(40)])
    np.testing.assert_array_equal(np.isnan(got), np.isnan(m.xyz))
    np.testing.assert_allclose(got[m.visible()], m.xyz[m.visible()] * 1000, atol=1e-6)
    # And the other way: a TRC written by OpenSim (missing markers as "nan", frames from 1) reads here.
    opensim.TRCFileAdapter().write(table, str(tmp_path / "opensim.trc"))
    theirs = read_trc(tmp_path / "opensim.trc")
    assert theirs.labels == m.labels and theirs.rate_hz == 120.0
    np.testing.assert_array_equal(theirs.visible(), m.visible())
    np.testing.assert_allclose(theirs.xyz[m.visible()], m.xyz[m.visible()], atol=1e-9)


@pytest.mark.parametrize("units, scale", [("m", 1.0), ("cm", 100.0), ("in", 1 / 0.0254)])
def test_trc_units(tmp_path, units, scale):
    m = _markers()
    write_trc(tmp_path / "a.trc", m, units)
    row = (tmp_path / "a.trc").read_text().split("\n")[6].split("\t")
    assert float(row[2]) == pytest.approx(m.xyz[0, 0, 0] * scale, rel=1e-9)
    np.testing.assert_allclose(read_trc(tmp_path / "a.trc").xyz, m.xyz, atol=1e-9)
    # --units overrides what the file says
    np.testing.assert_allclose(read_trc(tmp_path / "a.trc", units="mm").xyz, m.xyz * scale / 1000, atol=1e-9)


def test_trc_refuses_labels_it_cannot_hold(tmp_path):
    m = _markers()
    m.labels[1] = "A\tB"
    with pytest.raises(TrcError, match="cannot stand in a TRC column"):
        write_trc(tmp_path / "a.trc", m)


def _damaged(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("edit, match", [
    (lambda t: t[: len(t) // 2], "truncated"),                          # cut mid-row
    (lambda t: t[: t.rindex("\n", 0, len(t) - 1) + 1], "truncated"),    # cut on a row boundary
    (lambda t: t.replace("PathFileType", "PathFile"), "not a TRC file"),
    (lambda t: t.replace("\n120\t", "\nfast\t", 1), "numbers"),
    (lambda t: t.replace("\tmm\t", "\tfurlong\t", 1), "unknown unit"),
    (lambda t: t.replace("LFHD", "SACR", 1), "repeat"),
    (lambda t: t.replace("\n1005\t", "\n1005x\t", 1), "not a number"),
    (lambda t: "\n".join(t.split("\n")[:3]), "not a TRC file"),
])
def test_damaged_trc_is_one_error_naming_the_file(tmp_path, edit, match):
    write_trc(tmp_path / "a.trc", _markers())
    bad = _damaged(tmp_path, "bad.trc", edit((tmp_path / "a.trc").read_text()))
    with pytest.raises(TrcError, match=match) as e:
        read_trc(bad)
    assert str(bad) in str(e.value) and "\n" not in str(e.value)


def test_csv_round_trips_everything(tmp_path):
    m = _markers()
    m.cameras[0, 0] = (1 << 63) | 1                              # past a float64's exact integers
    write_csv(tmp_path / "a.csv", m)
    back = read_csv(tmp_path / "a.csv")
    assert back.labels == m.labels and back.rate_hz == m.rate_hz and back.first_frame == m.first_frame
    np.testing.assert_allclose(back.xyz, m.xyz, rtol=1e-11, atol=0)   # 12 significant digits
    np.testing.assert_allclose(back.residual, m.residual, rtol=1e-11, atol=0)
    np.testing.assert_array_equal(back.cameras, m.cameras)
    np.testing.assert_array_equal(back.filled, m.filled)


def test_csv_layout_as_documented(tmp_path):
    m = _markers(F=3)
    write_csv(tmp_path / "a.csv", m, units="mm")
    lines = (tmp_path / "a.csv").read_text().splitlines()
    assert lines[0] == "# mocap-rig markers v1; rate_hz=120.0; first_frame=1000; units=mm"
    head = lines[1].split(",")
    assert head[:8] == ["frame", "time_s", "LFHD:x", "LFHD:y", "LFHD:z", "LFHD:residual", "LFHD:cameras", "LFHD:filled"]
    row = lines[2].split(",")
    assert row[0] == "1000" and float(row[1]) == pytest.approx(1000 / 120)
    assert float(row[2]) == pytest.approx(m.xyz[0, 0, 0] * 1000)
    np.testing.assert_allclose(read_csv(tmp_path / "a.csv").xyz, m.xyz, atol=1e-12, equal_nan=True)


def test_a_foreign_csv_without_the_comment_line(tmp_path):
    # What a script might write: no comment line, xyz columns only, millimetres.
    p = tmp_path / "x.csv"
    p.write_text("frame,time_s,A:x,A:y,A:z\n5,0.05,1,2,3\n6,0.06,4,5,6\n7,0.07,,,\n")
    m = read_csv(p, units="mm")
    assert m.rate_hz == pytest.approx(100.0) and m.first_frame == 5
    np.testing.assert_allclose(m.xyz[1, 0], [0.004, 0.005, 0.006])
    assert not m.visible()[2, 0]


@pytest.mark.parametrize("edit, match", [
    (lambda t: t[:-7], "truncated"),
    (lambda t: t.replace("frame,time_s", "frame,t", 1), "must start with 'frame,time_s'"),
    (lambda t: t.replace("LFHD:y", "LFHD:q", 1), "is not LABEL:x"),
    (lambda t: t.replace("rate_hz=120.0", "rate_hz=fast", 1), "not a number"),
    (lambda t: t.replace("\n1002,", "\n1003,", 1), "consecutive"),
    (lambda t: t.replace("units=m", "units=parsec", 1), "unknown unit"),
])
def test_damaged_csv_is_one_error_naming_the_file(tmp_path, edit, match):
    write_csv(tmp_path / "a.csv", _markers())
    bad = _damaged(tmp_path, "bad.csv", edit((tmp_path / "a.csv").read_text()))
    with pytest.raises(CsvError, match=match) as e:
        read_csv(bad)
    assert str(bad) in str(e.value) and "\n" not in str(e.value)


@pytest.mark.parametrize("write, read, error", [(write_trc, read_trc, TrcError), (write_csv, read_csv, CsvError)],
                         ids=["trc", "csv"])
def test_byte_flips_never_escape_as_other_errors(tmp_path, write, read, error):
    path = tmp_path / f"a.{error.__name__[:3].lower()}"
    write(path, _markers(F=10))
    raw = path.read_bytes()
    rng = np.random.default_rng(5)
    for _ in range(60):
        b = bytearray(raw)
        b[int(rng.integers(0, len(b)))] ^= int(rng.integers(1, 256))
        bad = tmp_path / f"flip{path.suffix}"
        bad.write_bytes(bytes(b))
        try:
            m = read(bad)
        except error as e:
            assert str(bad) in str(e) and "\n" not in str(e)
        else:
            assert m.n_markers == 4
