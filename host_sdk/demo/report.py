"""The demo's report: DIR/report.html with one PNG per plot beside it, and the summary table.

Plots: the sync table and sync-test's skew and residual plot, calibration residuals per camera
(geometry.report's calibration report), the 3D error of the labelled markers against the
simulation's truth beside its floor, foot slide before and after cleanup, and the cameras
round the capture volume.
"""

from __future__ import annotations

import html
import logging
from pathlib import Path

import numpy as np

from host_sdk.plots import pyplot, save_figure

from .pipeline import DemoResult
from .truth import GROSS_M

__all__ = ["write_report", "summary_lines", "PLOTS"]

log = logging.getLogger(__name__)

PLOTS = ("sync.png", "calibration.png", "error.png", "footslide.png", "cameras.png")
_DPI = 90


def _fmt(x, spec: str = ".3f") -> str:
    return "n/a" if x is None else (format(x, spec) if isinstance(x, (int, float)) else str(x))


def summary_lines(res: DemoResult) -> list[str]:
    """The summary table printed at the end of `mocap-rig demo`."""
    f = res.figures
    rows = [("sync-test", f.get("sync_verdict")),
            ("calibration RMS", f"{_fmt(f.get('calibration_rms_px'), '.4f')} px"),
            ("wand length", f"{_fmt(f.get('wand_length_mm'), '.2f')} mm mean, {_fmt(f.get('wand_length_sd_mm'))} mm SD"),
            ("camera position error", f"{_fmt(f.get('camera_position_error_mm'), '.2f')} mm at worst"),
            ("labelled", f"{_fmt(100 * f['labelled_fraction'], '.2f')} % of {f.get('points')} points, "
                         f"{f.get('gaps_filled')} gaps filled over {f.get('frames')} frames"),
            ("ghost markers", f"{f.get('ghosts')} points at no marker of the scene "
                              f"({_fmt(100 * f['ghost_fraction'] if f.get('ghost_fraction') is not None else None, '.3f')} %); "
                              f"{f.get('ghost_hypotheses_rejected')} two-view hypotheses rejected as ghosts"),
            ("marker RMS vs truth", f"{_fmt(f.get('marker_rms_mm'), '.4f')} mm, floor "
                                    f"{_fmt(f.get('marker_rms_floor_mm'), '.4f')} mm = "
                                    f"{_fmt(f.get('marker_rms_ratio'), '.3f')}x over the same "
                                    f"{f.get('compared_samples')} raw samples (no filled, no smoothed; the floor "
                                    f"with the L-frame's world frame {_fmt(f.get('marker_rms_lframe_floor_mm'), '.4f')} mm); "
                                    f"{f.get('marker_gross_errors')} of {f.get('marker_samples')} off by > "
                                    f"{1e3 * GROSS_M:.0f} mm, RMS with them {_fmt(f.get('marker_rms_all_mm'), '.3f')} mm"),
            ("skeleton solve", f"{_fmt(f.get('solve_rms_mm'), '.2f')} mm marker RMS"),
            ("foot slide", f"{_fmt(f.get('foot_slide_mm_before'), '.2f')} mm -> "
                           f"{_fmt(f.get('foot_slide_mm_after'), '.4f')} mm mean during plants")]
    w = max(len(k) for k, _ in rows)
    out = [f"{k:<{w}}  {v}" for k, v in rows]
    out.append("stages: " + ", ".join(f"{k} {v:.1f} s" for k, v in res.stage_s.items()))
    out += [f"{k:<{w}}  {v}" for k, v in res.files.items()]
    return out


def _plot_error(res: DemoResult, path: Path) -> None:
    plt = pyplot()
    fig, (ax_h, ax_m) = plt.subplots(1, 2, figsize=(11, 4))
    if res.error_mm is not None:
        # the samples both measured, as the figures compare them
        both = np.isfinite(res.error_mm) & (res.error_mm <= 1e3 * GROSS_M) & np.isfinite(res.floor_error_mm)
        e, fl = res.error_mm[both], res.floor_error_mm[both]
        hi = float(np.percentile(np.r_[e, fl], 99.5)) if e.size else 1.0
        bins = np.linspace(0, hi, 60)
        ax_h.hist(e, bins=bins, alpha=0.6, label=f"chain (RMS {_fmt(res.figures['marker_rms_mm'])} mm)")
        ax_h.hist(fl, bins=bins, alpha=0.6,
                  label=f"floor: true cameras and matches (RMS {_fmt(res.figures['marker_rms_floor_mm'])} mm)")
        ax_h.set_xlabel("3D error against the simulation's truth (mm)")
        ax_h.set_ylabel("marker samples")
        ax_h.legend(fontsize=8)
        with np.errstate(invalid="ignore"):
            rms = np.sqrt(np.nanmean(np.where(res.error_mm <= 1e3 * GROSS_M, res.error_mm, np.nan) ** 2, axis=0))
        labels = [lab for lab in res.markers.labels if not lab.startswith("*")][:len(rms)]
        ax_m.bar(range(len(rms)), rms)
        ax_m.set_xticks(range(len(rms)), labels, rotation=90, fontsize=6)
        ax_m.set_ylabel("RMS error per marker (mm)")
    else:
        ax_h.text(0.5, 0.5, "no ground truth on this rig", ha="center")
    fig.tight_layout()
    save_figure(fig, path, _DPI)


def _plot_footslide(res: DemoResult, path: Path) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    feet = list(res.footskate["feet"].items())
    x = np.arange(len(feet))
    for k, (key, name) in enumerate((("slide_before", "before"), ("slide_after", "after"))):
        mean = [f[key]["mean_mm"] for _, f in feet]
        mx = [f[key]["max_mm"] for _, f in feet]
        ax.bar(x + (k - 0.5) * 0.38, mean, 0.38, yerr=[np.zeros(len(mx)), np.subtract(mx, mean)], capsize=4,
               label=f"{name} cleanup (bar mean, whisker max)")
    ax.set_xticks(x, [n for n, _ in feet])
    ax.set_ylabel("foot slide during plants (mm)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, _DPI)


def _plot_cameras(res: DemoResult, path: Path) -> None:
    plt = pyplot()
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    for i, cam in enumerate(res.calibration.cameras.values()):
        c = cam.center
        look = cam.R.T @ np.array([0.0, 0.0, 0.6])  # the optical axis, 0.6 m of it
        ax.scatter(*c, color="C0", marker="s", label="calibrated camera" if i == 0 else None)
        ax.plot(*np.c_[c, c + look], color="C0", lw=1)
        ax.text(*c, cam.name, fontsize=7)
    for i, cam in enumerate(res.true_cameras or []):
        ax.scatter(*cam.center, color="C3", marker="x", label="true camera" if i == 0 else None)
    if res.markers is not None:
        X = res.markers.xyz[::10].reshape(-1, 3)
        X = X[np.isfinite(X).all(axis=1)]
        ax.scatter(*X.T, s=1, color="C2", alpha=0.4, label="reconstructed markers (every 10th frame)")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    save_figure(fig, path, _DPI)


def _sync_table(report) -> str:
    head = ("camera", "verdict", "received", "dropped", "duplicated", "residual p99 µs", "skew µs", "drift ppm")
    rows = "".join("<tr>" + "".join(f"<td>{html.escape(_fmt(x, '.1f'))}</td>" for x in (
        v.name, v.verdict, v.received, v.dropped, v.duplicated, v.residual_us_p99, v.skew_us, v.drift_ppm)) + "</tr>"
        for v in report.cameras)
    return ("<table><tr>" + "".join(f"<th>{h}</th>" for h in head) + f"</tr>{rows}</table>"
            f"<p>{html.escape(report.verdict)}{': ' + html.escape('; '.join(report.reasons)) if report.reasons else ''}</p>")


def write_report(res: DemoResult, out: str | Path) -> Path:
    """DemoResult -> out/report.html (and its PNGs in out); -> the page's path."""
    from host_sdk.geometry.report import plot_calibration_report
    from host_sdk.plots import plot_sync_report

    out = Path(out)
    plot_sync_report(res.sync_report, out / "sync.png")
    plot_calibration_report(res.calibration, out / "calibration.png", wand_lengths_m=res.calibration.wand.lengths_m)
    _plot_error(res, out / "error.png")
    _plot_footslide(res, out / "footslide.png")
    _plot_cameras(res, out / "cameras.png")
    table = "".join(f"<tr><td>{html.escape(line.split('  ', 1)[0])}</td><td>{html.escape(line.split('  ', 1)[-1].strip())}</td></tr>"
                    for line in summary_lines(res) if "  " in line)
    files = "".join(f'<li><a href="{html.escape(Path(p).name)}">{html.escape(Path(p).name)}</a> ({k})</li>'
                    for k, p in res.files.items() if Path(p).parent == out)
    sections = [("Sync", _sync_table(res.sync_report) + '<img src="sync.png" alt="sync-test skew and residuals">'),
                ("Calibration", '<img src="calibration.png" alt="calibration residuals per camera">'),
                ("3D error against the simulation's truth", '<img src="error.png" alt="3D marker error">'),
                ("Foot slide before and after cleanup", '<img src="footslide.png" alt="foot slide">'),
                ("Cameras and capture volume", '<img src="cameras.png" alt="cameras and volume">')]
    # each image marks itself when the browser has decoded it (data-loaded 1) or failed (0)
    mark = ' onload="this.dataset.loaded=1" onerror="this.dataset.loaded=0"'
    body = "".join(f"<h2>{t}</h2>{c.replace('<img ', '<img' + mark + ' ')}" for t, c in sections)
    page = (f"<!doctype html><html><head><meta charset='utf-8'><title>mocap-rig demo</title>"
            "<style>body{font-family:sans-serif;max-width:1000px;margin:auto}td,th{padding:2px 8px;text-align:left}"
            "img{max-width:100%}</style></head><body><h1>mocap-rig demo</h1>"
            f"<table>{table}</table><h2>Files</h2><ul>{files}</ul>{body}</body></html>")
    path = out / "report.html"
    path.write_text(page, encoding="utf-8")
    return path
