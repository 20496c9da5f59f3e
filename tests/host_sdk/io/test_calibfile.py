"""Calibration TOML files: bit-exact round trip, version checks, errors naming file and key, age warning."""

import logging
import math
import tomllib
from datetime import datetime, timedelta, timezone

import numpy as np
import pytest
import tomli_w

from host_sdk.geometry.calibration import CALIBRATION_VERSION, Calibration, CameraResiduals, WandStats
from host_sdk.geometry.camera import CameraModel
from host_sdk.io.calibfile import CalibrationFileError, load_calibration, save_calibration

DATE = datetime(2026, 12, 1, 9, 30, 5, tzinfo=timezone.utc)


def _cal(rng=None) -> Calibration:
    rng = rng or np.random.default_rng(7)
    cams, res = {}, {}
    for i in range(3):
        eye = rng.normal(size=3) * 2 + [0, 0, 2]
        cam = CameraModel.look_at(f"cam{i}", (1280, 800), 900 + rng.random() * 100, eye, [0.1, 0.2, 0.3],
                                  dist=rng.normal(size=5) * 0.05)
        cam.K[0, 2] += rng.random() / 3  # non-round values: the round trip must keep every bit
        cams[cam.name] = cam
        res[cam.name] = CameraResiduals(rms_px=rng.random(), max_px=1 + rng.random(), samples=500 + i,
                                        views=20, coverage=rng.random())
    return Calibration(cams, res, WandStats(0.50012345678, 0.000321, 1234, 0.5), DATE, "wand", CALIBRATION_VERSION)


def _write(path, doc):
    path.write_text(tomli_w.dumps(doc))
    return path


def test_round_trip_is_bit_exact(tmp_path):
    cal = _cal()
    path = save_calibration(cal, tmp_path / "rig.toml")
    back = load_calibration(path, now=DATE)
    assert list(back.cameras) == list(cal.cameras)
    for name, cam in cal.cameras.items():
        b = back.cameras[name]
        assert b.size == cam.size
        for attr in ("K", "dist", "R", "t"):
            # bit-exact: compare the raw bytes, not within a tolerance
            assert getattr(b, attr).tobytes() == getattr(cam, attr).tobytes(), (name, attr)
        assert back.residuals[name] == cal.residuals[name]
    assert back.wand == cal.wand
    assert back.date == DATE and back.method == "wand" and back.version == CALIBRATION_VERSION
    text = path.read_text()
    assert "rvec" in text and "2026-12-01" in text  # readable rotation and ISO date for humans


def test_nan_residuals_and_no_wand_survive(tmp_path):
    cal = _cal()
    cal.wand = None
    cal.residuals["cam1"] = CameraResiduals(rms_px=0.3)  # max_px and coverage unknown (NaN)
    back = load_calibration(save_calibration(cal, tmp_path / "c.toml"), now=DATE)
    assert back.wand is None
    assert math.isnan(back.residuals["cam1"].max_px) and math.isnan(back.residuals["cam1"].coverage)


def test_rvec_alone_gives_the_rotation(tmp_path):
    import cv2

    cal = _cal()
    path = save_calibration(cal, tmp_path / "c.toml")
    doc = tomllib.loads(path.read_text())
    del doc["camera"][0]["R"]
    back = load_calibration(_write(tmp_path / "edited.toml", doc), now=DATE)
    R_ref = cv2.Rodrigues(cv2.Rodrigues(cal.cameras["cam0"].R)[0])[0]
    np.testing.assert_allclose(back.cameras["cam0"].R, R_ref, atol=1e-12)
    np.testing.assert_allclose(back.cameras["cam0"].R, cal.cameras["cam0"].R, atol=1e-9)


def test_old_file_warns_and_fresh_does_not(tmp_path, caplog):
    path = save_calibration(_cal(), tmp_path / "c.toml")
    with caplog.at_level(logging.WARNING, logger="host_sdk.io.calibfile"):
        load_calibration(path, max_age_days=30, now=DATE + timedelta(days=10))
    assert not caplog.records
    with caplog.at_level(logging.WARNING, logger="host_sdk.io.calibfile"):
        cal = load_calibration(path, max_age_days=30, now=DATE + timedelta(days=45))
    assert len(caplog.records) == 1 and "45 days old" in caplog.records[0].getMessage()
    assert str(path) in caplog.records[0].getMessage()
    assert any("days old" in w for w in cal.quality_warnings(now=DATE + timedelta(days=45), check_age=True))


def test_newer_version_is_refused(tmp_path):
    doc = tomllib.loads(save_calibration(_cal(), tmp_path / "c.toml").read_text())
    doc["version"] = CALIBRATION_VERSION + 1
    path = _write(tmp_path / "new.toml", doc)
    with pytest.raises(CalibrationFileError, match=r"new\.toml: version: is 2, newer .*upgrade"):
        load_calibration(path)
    del doc["version"]
    with pytest.raises(CalibrationFileError, match=r"version: missing"):
        load_calibration(_write(tmp_path / "nov.toml", doc))


@pytest.mark.parametrize("edit, key", [
    (lambda d: d["camera"][1].pop("K"), r"camera\[1\] \(cam1\)\.K: missing"),
    (lambda d: d["camera"][0].__setitem__("dist", [0.1, 0.2]), r"camera\[0\] \(cam0\)\.dist: expected shape \(5,\)"),
    (lambda d: d["camera"][2].__setitem__("size", [640]), r"camera\[2\] \(cam2\)\.size"),
    (lambda d: d["camera"][0]["R"][0].__setitem__(0, 2.0), r"camera\[0\] \(cam0\)\.R: is not a rotation"),
    (lambda d: d["camera"][0]["rvec"].__setitem__(0, 0.5), r"camera\[0\] \(cam0\)\.rvec: disagrees with R"),
    (lambda d: d["camera"][1]["residuals"].__setitem__("rms_px", "low"), r"residuals\.rms_px: expected a number"),
    (lambda d: d.__setitem__("date", "yesterday"), r"date: expected an ISO 8601"),
    (lambda d: d["camera"][1].__setitem__("name", "cam0"), r"\.name: appears twice"),
])
def test_bad_file_names_file_and_key(tmp_path, edit, key):
    doc = tomllib.loads(save_calibration(_cal(), tmp_path / "c.toml").read_text())
    edit(doc)
    path = _write(tmp_path / "bad.toml", doc)
    with pytest.raises(CalibrationFileError, match=key) as info:
        load_calibration(path)
    assert str(info.value).startswith(str(path)) and "\n" not in str(info.value)


def test_unreadable_files(tmp_path):
    with pytest.raises(CalibrationFileError, match="cannot read"):
        load_calibration(tmp_path / "absent.toml")
    (tmp_path / "junk.toml").write_text("version = = 1\n")
    with pytest.raises(CalibrationFileError, match=r"junk\.toml: not valid TOML"):
        load_calibration(tmp_path / "junk.toml")


def test_save_over_the_input_is_atomic(tmp_path, monkeypatch):
    from host_sdk.io import atomic

    path = save_calibration(_cal(), tmp_path / "c.toml")
    before = path.read_bytes()
    moved = _cal(np.random.default_rng(8))

    def full_disk(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(atomic.os, "fsync", full_disk)
    with pytest.raises(CalibrationFileError, match=r"c\.toml: cannot write the calibration file \(No space"):
        save_calibration(moved, path)
    assert path.read_bytes() == before  # the input survives a failed write
    assert [p.name for p in tmp_path.iterdir()] == ["c.toml"]
    monkeypatch.undo()
    save_calibration(moved, path)
    assert load_calibration(path, now=DATE).cameras["cam0"].K.tobytes() == moved.cameras["cam0"].K.tobytes()
