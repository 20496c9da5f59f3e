"""PNG quality reports of a calibration (matplotlib, drawn off-screen with the Agg backend).

`plot_intrinsics_report`: one camera's corners and residuals over the image, the coverage grid,
per-image errors and the size of the distortion. `plot_calibration_report`: any Calibration (the
wand engineer's too): per-camera RMS, samples and coverage against the gates, the wand length
histogram when the lengths are given, and the warnings.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from host_sdk.plots import pyplot, save_figure

from .calibration import Calibration, QualityGates

if TYPE_CHECKING:
    from .intrinsics import IntrinsicsResult

__all__ = ["plot_intrinsics_report", "plot_calibration_report"]


def _warnings_box(ax, warnings: list[str]) -> None:
    ax.axis("off")
    text = "\n".join(f"! {w}" for w in warnings) if warnings else "all quality gates passed"
    ax.text(0, 1, text, va="top", ha="left", fontsize=8, wrap=True, color="firebrick" if warnings else "darkgreen",
            transform=ax.transAxes)


def _distortion_shift(camera, step: int = 20) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(H', W') grid u, v and how far the distortion moves each pixel (px)."""
    w, h = camera.size
    u, v = np.meshgrid(np.arange(0, w, step, dtype=float), np.arange(0, h, step, dtype=float))
    uv = np.stack([u.ravel(), v.ravel()], 1)
    xn = camera.undistort_points(uv)
    pinhole = camera.normalized_to_pixels(xn)  # the same point with no distortion
    return u, v, np.hypot(*(pinhole - uv).T).reshape(u.shape)


def plot_intrinsics_report(result: "IntrinsicsResult", path: str | Path, gates: QualityGates | None = None,
                           arrow_gain: float = 50.0) -> Path:
    """IntrinsicsResult -> PNG at path: corners and residuals (arrows arrow_gain x), coverage, per-image RMS."""
    plt = pyplot()
    gates = gates or QualityGates()
    cam = result.camera
    w, h = cam.size
    fig = plt.figure(figsize=(13, 8))
    grid = fig.add_gridspec(2, 3, height_ratios=[3, 2])
    ax_img, ax_dist, ax_bar = fig.add_subplot(grid[0, :2]), fig.add_subplot(grid[0, 2]), fig.add_subplot(grid[1, :2])
    ax_txt = fig.add_subplot(grid[1, 2])
    uv = np.concatenate([result.corners[v].uv for v in result.images_used])
    res = np.concatenate([result.residuals_uv[v] for v in result.images_used])
    gx, gy = 8, 6  # the grid coverage_fraction counts
    col = np.clip(((uv[:, 0] + 0.5) * gx / w).astype(int), 0, gx - 1)
    row = np.clip(((uv[:, 1] + 0.5) * gy / h).astype(int), 0, gy - 1)
    hits = np.zeros((gy, gx))
    np.add.at(hits, (row, col), 1)
    ax_img.imshow(hits > 0, extent=(-0.5, w - 0.5, h - 0.5, -0.5), cmap="Greens", alpha=0.25, vmin=0, vmax=1.5)
    mag = np.hypot(*res.T)
    sc = ax_img.scatter(uv[:, 0], uv[:, 1], c=mag, s=6, cmap="viridis")
    ax_img.quiver(uv[:, 0], uv[:, 1], res[:, 0] * arrow_gain, -res[:, 1] * arrow_gain, angles="xy",
                  scale_units="xy", scale=1, width=0.0015, color="crimson")
    ax_img.set_xlim(-0.5, w - 0.5)
    ax_img.set_ylim(h - 0.5, -0.5)
    ax_img.set_aspect("equal")
    ax_img.set_title(f"{cam.name}: {result.samples} corners in {len(result.images_used)} images, coverage "
                     f"{100 * result.coverage:.0f}% (residuals x{arrow_gain:g})", fontsize=9)
    fig.colorbar(sc, ax=ax_img, label="reprojection error (px)", shrink=0.8)
    u, v, shift = _distortion_shift(cam)
    cs = ax_dist.contourf(u, v, shift, levels=12, cmap="magma")
    ax_dist.set_ylim(h - 0.5, -0.5)
    ax_dist.set_aspect("equal")
    ax_dist.set_title("distortion: shift from pinhole (px)", fontsize=9)
    fig.colorbar(cs, ax=ax_dist, shrink=0.8)
    names = [Path(v).name for v in result.images_used]
    errs = [result.per_image_rms_px[v] for v in result.images_used]
    ax_bar.bar(range(len(errs)), errs, color="steelblue")
    ax_bar.axhline(result.rms_px, color="k", lw=1, label=f"overall RMS {result.rms_px:.3f} px")
    ax_bar.axhline(gates.max_rms_px, color="firebrick", lw=1, ls="--", label=f"gate {gates.max_rms_px:g} px")
    ax_bar.set_xticks(range(len(errs)), names, rotation=60, ha="right", fontsize=7)
    ax_bar.set_ylabel("RMS per image (px)")
    ax_bar.legend(fontsize=8)
    K, d = cam.K, cam.dist
    lines = [f"fx {K[0, 0]:.2f}  fy {K[1, 1]:.2f}", f"cx {K[0, 2]:.2f}  cy {K[1, 2]:.2f}",
             "dist " + " ".join(f"{x:.4g}" for x in d), f"{len(result.rejected)} image(s) rejected"]
    lines += [f"  {Path(v).name}: {why[:60]}" for v, why in list(result.rejected.items())[:12]] + [""]
    lines += result.to_calibration().quality_warnings(gates) or ["all quality gates passed"]
    ax_txt.axis("off")
    ax_txt.text(0, 1, "\n".join(lines), va="top", ha="left", fontsize=8, family="monospace", wrap=True,
                transform=ax_txt.transAxes)
    fig.suptitle(f"mocap-rig intrinsics: {result.pattern}", fontsize=11)
    fig.tight_layout()
    return save_figure(fig, path, dpi=90)


def plot_calibration_report(cal: Calibration, path: str | Path, gates: QualityGates | None = None,
                            wand_lengths_m: np.ndarray | None = None) -> Path:
    """Calibration -> PNG at path: per-camera RMS, samples, coverage against the gates; wand lengths (N,) m."""
    plt = pyplot()
    gates = gates or QualityGates()
    names = list(cal.cameras)
    res = [cal.residuals.get(n) for n in names]
    rms = [r.rms_px if r else math.nan for r in res]
    samples = [r.samples if r else 0 for r in res]
    cover = [100 * r.coverage if r and math.isfinite(r.coverage) else math.nan for r in res]
    has_wand = wand_lengths_m is not None and np.isfinite(np.asarray(wand_lengths_m, float)).any()
    fig, axes = plt.subplots(2, 2, figsize=(11, 7))
    x = np.arange(len(names))
    for ax, values, gate, label in ((axes[0, 0], rms, gates.max_rms_px, "reprojection RMS (px)"),
                                    (axes[0, 1], samples, gates.min_samples, "samples (observations)"),
                                    (axes[1, 0], cover, 100 * gates.min_coverage, "image coverage (%)")):
        ax.bar(x, values, color="steelblue")
        ax.axhline(gate, color="firebrick", ls="--", lw=1, label=f"gate {gate:g}")
        ax.set_xticks(x, names, rotation=45, ha="right", fontsize=8)
        ax.set_ylabel(label)
        ax.legend(fontsize=8)
    if has_wand:
        mm = 1000 * np.asarray(wand_lengths_m, float)
        mm = mm[np.isfinite(mm)]
        ax = axes[1, 1]
        ax.hist(mm, bins=min(60, max(10, mm.size // 20)), color="gray")
        title = f"wand length {mm.mean():.2f} +- {mm.std(ddof=1) if mm.size > 1 else 0:.2f} mm (SD)"
        if cal.wand is not None and math.isfinite(cal.wand.nominal_m):
            ax.axvline(1000 * cal.wand.nominal_m, color="firebrick", lw=1, label="nominal")
            ax.legend(fontsize=8)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("mm")
    else:
        _warnings_box(axes[1, 1], cal.quality_warnings(gates))
    fig.suptitle(f"mocap-rig calibration ({cal.method or 'unknown method'}, {cal.date.isoformat()})", fontsize=11)
    if has_wand:  # the warnings still belong on the page
        fig.text(0.01, 0.005, "; ".join(cal.quality_warnings(gates)) or "all quality gates passed", fontsize=7)
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    return save_figure(fig, path, dpi=90)
