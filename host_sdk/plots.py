"""PNG reports (matplotlib, drawn off-screen): the one place matplotlib is set up, and sync-test's plot."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def pyplot():
    """matplotlib.pyplot on the off-screen Agg backend: reports are files, no display is needed.

    Imported on first use: matplotlib costs a second at import, and most commands draw nothing.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: str | Path, dpi: int) -> Path:
    """Write fig as a PNG at path and free it."""
    fig.savefig(path, dpi=dpi)
    pyplot().close(fig)
    return Path(path)


def plot_sync_report(report, path: str | Path) -> Path:
    """Skew and association residual per camera over the run -> PNG at path."""
    plt = pyplot()
    fig, (ax_skew, ax_res) = plt.subplots(2, 1, figsize=(10, 7), sharex=True)
    offsets = [v.exposure_offset_us for v in report.cameras if v.exposure_offset_us is not None and v.hardware_sync]
    ref = float(np.median(offsets)) if offsets else 0.0
    for v in report.cameras:
        t, res, off = report.series.get(v.name, (np.empty(0),) * 3)
        label = f"{v.name} ({v.verdict})"
        ok = np.isfinite(t) & np.isfinite(off)
        ax_skew.plot(t[ok], off[ok] - ref, ".", ms=2, label=label)
        ok = np.isfinite(t) & np.isfinite(res)
        ax_res.plot(t[ok], res[ok], ".", ms=2, label=label)
    ax_skew.set_ylabel("exposure skew vs rig median (µs)")
    ax_res.set_ylabel("timestamp residual (µs)")
    ax_res.set_xlabel("time since first strobe (s)")
    ax_skew.set_title(f"mocap-rig sync-test: {report.verdict} at {report.rate_hz:g} Hz")
    ax_skew.legend(fontsize=7, ncol=4, markerscale=4)
    for ax in (ax_skew, ax_res):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return save_figure(fig, path, dpi=100)
