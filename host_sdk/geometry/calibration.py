"""The rig's calibration: calibrated cameras by name, how well they fit, and the quality gates.

Every calibration method (chessboard/ChArUco intrinsics, the seed's DLT, wand extrinsics) ends in
one `Calibration`; `quality_warnings` turns its statistics into the warnings shown at the end of a
calibration and when one is loaded. Units are SI (metres) inside; the wand's figures are shown in
millimetres because that is the size a user reads off a ruler.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from datetime import datetime, timezone
from typing import Sequence

import numpy as np

from .camera import CameraModel
from .errors import CalibrationError

__all__ = ["CALIBRATION_VERSION", "CameraResiduals", "WandStats", "QualityGates", "Calibration",
           "coverage_fraction", "utc_now"]

CALIBRATION_VERSION = 1


def utc_now() -> datetime:
    """The current time, UTC, to the second (what a calibration file records)."""
    return datetime.now(timezone.utc).replace(microsecond=0)


def coverage_fraction(uv: np.ndarray, size: tuple[int, int], grid: tuple[int, int] = (8, 6)) -> float:
    """(N, 2) pixel observations -> fraction of a cols x rows grid over the image holding at least one.

    NaN rows (missed observations) are ignored. A calibration whose points sit in the middle of the
    image says little about the distortion at its edges; this is the number that shows it.
    """
    uv = np.asarray(uv, float).reshape(-1, 2)
    w, h = size
    gx, gy = grid
    ok = np.all(np.isfinite(uv), axis=1)
    u, v = uv[ok, 0], uv[ok, 1]
    inside = (u >= -0.5) & (u < w - 0.5) & (v >= -0.5) & (v < h - 0.5)
    col = np.clip(((u[inside] + 0.5) * gx / w).astype(int), 0, gx - 1)
    row = np.clip(((v[inside] + 0.5) * gy / h).astype(int), 0, gy - 1)
    return float(np.unique(row * gx + col).size) / (gx * gy)


@dataclass
class CameraResiduals:
    """How well one camera fits: reprojection RMS (px), worst residual (px), observations used
    (`samples`: corners or marker sightings), views used (images or wand frames), image coverage
    (0..1, see `coverage_fraction`)."""

    rms_px: float
    max_px: float = math.nan
    samples: int = 0
    views: int = 0
    coverage: float = math.nan


@dataclass
class WandStats:
    """The wand as reconstructed over a calibration, in metres.

    length_mean_m, length_sd_m: end-to-end length triangulated with the final cameras, over
    samples frames; nominal_m: the length the wand was built to (NaN when unknown). What a
    calibration file keeps ends there; a fresh wand calibration also has rms_px (all
    reprojections), per_camera_rms_px (C,), samples_per_camera (C,) frames with the whole
    wand labelled, and lengths_m (samples,) each frame's length, for the report's histogram
    (diagnostics of the run: equality compares what a file keeps).
    """

    length_mean_m: float
    length_sd_m: float
    samples: int
    nominal_m: float = math.nan
    rms_px: float = math.nan
    per_camera_rms_px: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False, compare=False)
    samples_per_camera: np.ndarray = field(default_factory=lambda: np.zeros(0, int), repr=False, compare=False)
    lengths_m: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False, compare=False)

    def as_dict(self, names: Sequence[str]) -> dict:
        """The figures a person reads (lengths in mm), with per-camera RMS and samples by name."""
        return {"rms_px": self.rms_px, "wand_length_mean_mm": self.length_mean_m * 1e3,
                "wand_length_sd_mm": self.length_sd_m * 1e3, "n_frames": self.samples,
                "cameras": {n: {"rms_px": float(r), "samples": int(s)}
                            for n, r, s in zip(names, self.per_camera_rms_px, self.samples_per_camera)}}


@dataclass
class QualityGates:
    """Thresholds beyond which a calibration earns a warning (the defaults suit marker capture)."""

    max_rms_px: float = 1.0
    min_samples: int = 100
    min_views: int = 8
    min_coverage: float = 0.5
    max_wand_sd_mm: float = 1.0
    max_wand_bias_mm: float = 2.0
    max_age_days: float = 30.0

    @classmethod
    def for_method(cls, method: str) -> "QualityGates":
        """The default gates for a calibration method: a DLT target is one view of a few surveyed points."""
        if method == "dlt":
            return cls(min_samples=12, min_views=1)  # twice the 6-point minimum
        return cls()


@dataclass
class Calibration:
    """Cameras by name, per-camera residuals, wand statistics, date (UTC), method, file version."""

    cameras: dict[str, CameraModel]
    residuals: dict[str, CameraResiduals] = field(default_factory=dict)
    wand: WandStats | None = None
    date: datetime = field(default_factory=utc_now)
    method: str = ""
    version: int = CALIBRATION_VERSION

    def __post_init__(self) -> None:
        if not self.cameras:
            raise CalibrationError("a calibration needs at least one camera; none was given")
        for name, cam in self.cameras.items():
            if cam.name != name:
                raise CalibrationError(f"camera stored under {name!r} is named {cam.name!r}; use one name for both")
        unknown = set(self.residuals) - set(self.cameras)
        if unknown:
            raise CalibrationError(f"residuals for unknown camera(s) {sorted(unknown)}; "
                                   f"the cameras are {sorted(self.cameras)}")
        if self.date.tzinfo is None:
            raise CalibrationError(f"calibration date {self.date.isoformat()} has no time zone; give it in UTC")
        self.date = self.date.astimezone(timezone.utc)

    def age_days(self, now: datetime | None = None) -> float:
        """Days since the calibration was made."""
        now = now if now is not None else datetime.now(timezone.utc)
        return (now - self.date).total_seconds() / 86400.0

    def quality_warnings(self, gates: QualityGates | None = None, now: datetime | None = None,
                         check_age: bool = False) -> list[str]:
        """The gates this calibration fails, one readable line each (empty when it passes them all).

        gates: None for the method's defaults (QualityGates.for_method). The age gate applies only
        with check_age (a calibration just made is never old).
        """
        g = gates or QualityGates.for_method(self.method)
        out: list[str] = []
        for name in self.cameras:
            r = self.residuals.get(name)
            if r is None:
                out.append(f"{name}: no residuals recorded; the calibration's quality is unknown")
                continue
            if not r.rms_px <= g.max_rms_px:
                out.append(f"{name}: reprojection RMS {r.rms_px:.3f} px is above {g.max_rms_px:g} px; "
                           "reject the worst views or recalibrate")
            if r.samples < g.min_samples:
                out.append(f"{name}: only {r.samples} observations (want >= {g.min_samples}); capture more")
            if r.views < g.min_views:
                out.append(f"{name}: only {r.views} views (want >= {g.min_views}); capture more")
            if math.isfinite(r.coverage) and r.coverage < g.min_coverage:
                out.append(f"{name}: observations cover {100 * r.coverage:.0f}% of the image "
                           f"(want >= {100 * g.min_coverage:.0f}%); move the target into the corners and edges")
        if self.wand is not None:
            w = self.wand
            sd_mm = 1000 * w.length_sd_m
            if not sd_mm <= g.max_wand_sd_mm:
                out.append(f"wand length SD {sd_mm:.2f} mm is above {g.max_wand_sd_mm:g} mm; "
                           "check the wand's markers and the camera sync")
            if math.isfinite(w.nominal_m):
                bias_mm = 1000 * (w.length_mean_m - w.nominal_m)
                if abs(bias_mm) > g.max_wand_bias_mm:
                    out.append(f"wand length mean {1000 * w.length_mean_m:.2f} mm is {bias_mm:+.2f} mm off its "
                               f"nominal {1000 * w.nominal_m:.2f} mm; check the wand length given")
        if check_age:
            old = self.age_warning(g.max_age_days, now)
            if old:
                out.append(old)
        return out

    def age_warning(self, max_age_days: float, now: datetime | None = None) -> str | None:
        """A warning line when the calibration is older than max_age_days, else None."""
        age = self.age_days(now)
        if age <= max_age_days:
            return None
        return (f"calibration is {age:.0f} days old (made {self.date.isoformat()}, older than "
                f"{max_age_days:g} days); recalibrate if the cameras may have moved")

    def summary_lines(self) -> list[str]:
        """The quality figures, one line per camera (plus the wand), for the end of a calibration."""
        lines = [f"calibration ({self.method or 'unknown method'}, {self.date.isoformat()}):"]
        for name in self.cameras:
            r = self.residuals.get(name)
            if r is None:
                lines.append(f"  {name}: no residuals")
                continue
            cov = f"{100 * r.coverage:.0f}%" if math.isfinite(r.coverage) else "n/a"
            lines.append(f"  {name}: RMS {r.rms_px:.4f} px, max {r.max_px:.3f} px, {r.samples} samples "
                         f"in {r.views} views, coverage {cov}")
        if self.wand is not None:
            w = self.wand
            lines.append(f"  wand: length {1000 * w.length_mean_m:.2f} mm +- {1000 * w.length_sd_m:.2f} mm (SD) "
                         f"over {w.samples} samples")
        return lines
