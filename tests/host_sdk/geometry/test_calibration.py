"""The Calibration type: validation and the quality gates' warnings."""

from datetime import datetime, timedelta, timezone

import numpy as np
import pytest

from host_sdk.geometry.calibration import Calibration, CameraResiduals, QualityGates, WandStats
from host_sdk.geometry.camera import CameraModel
from host_sdk.geometry.errors import CalibrationError

DATE = datetime(2026, 6, 1, 12, 0, 0, tzinfo=timezone.utc)
GOOD = CameraResiduals(rms_px=0.25, max_px=0.9, samples=1500, views=40, coverage=0.8)


def _cams(*names):
    return {n: CameraModel(n, (1280, 800), np.diag([900.0, 900.0, 1.0])) for n in names}


def test_a_good_calibration_passes_every_gate():
    cal = Calibration(_cams("a", "b"), {"a": GOOD, "b": GOOD}, WandStats(0.5002, 0.0004, 3000, 0.5), DATE, "wand")
    assert cal.quality_warnings(now=DATE + timedelta(days=1), check_age=True) == []
    lines = cal.summary_lines()
    assert any("a: RMS 0.2500 px" in line and "1500 samples in 40 views" in line and "80%" in line for line in lines)
    assert any("wand: length 500.20 mm +- 0.40 mm" in line for line in lines)


@pytest.mark.parametrize("res, wand, expect", [
    (CameraResiduals(1.4, 3.0, 1500, 40, 0.8), None, "b: reprojection RMS 1.400 px is above 1 px"),
    (CameraResiduals(float("nan"), samples=1500, views=40), None, "b: reprojection RMS nan px"),
    (CameraResiduals(0.3, 1.0, 60, 40, 0.8), None, "b: only 60 observations (want >= 100)"),
    (CameraResiduals(0.3, 1.0, 600, 3, 0.8), None, "b: only 3 views (want >= 8)"),
    (CameraResiduals(0.3, 1.0, 600, 30, 0.25), None, "b: observations cover 25% of the image (want >= 50%)"),
    (GOOD, WandStats(0.5, 0.0025, 3000, 0.5), "wand length SD 2.50 mm is above 1 mm"),
    (GOOD, WandStats(0.5031, 0.0004, 3000, 0.5), "wand length mean 503.10 mm is +3.10 mm off its nominal 500.00"),
])
def test_each_gate_warns(res, wand, expect):
    cal = Calibration(_cams("a", "b"), {"a": GOOD, "b": res}, wand, DATE, "wand")
    warnings = cal.quality_warnings()
    assert len(warnings) == 1 and warnings[0].startswith(expect), warnings


def test_gates_are_the_users_to_set_and_age_counts_only_when_asked():
    cal = Calibration(_cams("a"), {"a": GOOD}, date=DATE)
    assert cal.quality_warnings(QualityGates(max_rms_px=0.2))[0].startswith("a: reprojection RMS 0.250 px")
    later = DATE + timedelta(days=40)
    assert cal.quality_warnings(now=later) == []
    (old,) = cal.quality_warnings(now=later, check_age=True)
    assert "40 days old" in old and cal.age_days(later) == pytest.approx(40)
    assert cal.quality_warnings(QualityGates(max_age_days=60), now=later, check_age=True) == []
    missing = Calibration(_cams("a", "b"), {"a": GOOD}, date=DATE)
    assert missing.quality_warnings() == ["b: no residuals recorded; the calibration's quality is unknown"]


def test_invalid_calibrations_are_refused():
    with pytest.raises(CalibrationError, match="at least one camera"):
        Calibration({})
    with pytest.raises(CalibrationError, match="named 'a'"):
        Calibration({"x": _cams("a")["a"]})
    with pytest.raises(CalibrationError, match=r"unknown camera\(s\) \['z'\]"):
        Calibration(_cams("a"), {"z": GOOD})
    with pytest.raises(CalibrationError, match="no time zone"):
        Calibration(_cams("a"), date=datetime(2026, 1, 1))
    local = datetime(2026, 1, 1, 14, 0, tzinfo=timezone(timedelta(hours=2)))
    assert Calibration(_cams("a"), date=local).date == datetime(2026, 1, 1, 12, 0, tzinfo=timezone.utc)


def test_calibration_report_png(tmp_path):
    from host_sdk.geometry.report import plot_calibration_report

    bad = CameraResiduals(rms_px=1.5, max_px=4.0, samples=50, views=3, coverage=0.2)
    cal = Calibration(_cams("a", "b"), {"a": GOOD, "b": bad}, WandStats(0.5002, 0.0004, 3000, 0.5), DATE, "wand")
    lengths = np.random.default_rng(0).normal(0.5002, 0.0004, 3000)
    for wand in (lengths, None):
        path = plot_calibration_report(cal, tmp_path / f"r{wand is None}.png", wand_lengths_m=wand)
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 10_000
