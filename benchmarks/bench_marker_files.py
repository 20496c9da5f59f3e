"""Marker files: the cost of reading and writing the Qualisys trial (55 markers, 340 frames,
69 analog channels) against the libraries underneath, in the same process.

Peers: ezc3d alone (reading the file; writing it back) — our C3D layer is ezc3d plus the
spec's residual word, the parameter-section check and the Markers3D conversion, so the
ratio is that overhead; py-c3d (pure Python) reading the same file; OpenSim's TRCFileAdapter
writing and reading the same markers as TRC. Our CSV layout has no other writer: its
figures stand alone.

    python benchmarks/bench_marker_files.py [TRIAL.c3d]
"""

from __future__ import annotations

import sys
import tempfile
import time
import warnings
from pathlib import Path

import c3d as pyc3d
import ezc3d

from host_sdk.io.c3d import read_c3d, write_c3d
from host_sdk.io.csv import read_csv, write_csv
from host_sdk.io.trc import read_trc, write_trc

DEFAULT = Path(__file__).resolve().parent.parent.parent / "shared" / "data" / "c3d" / "ezc3d_Qualisys.c3d"


def best(fn, n: int = 5) -> float:
    """The fastest of n runs, seconds (the least disturbed by the other work on the machine)."""
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def py_c3d_read(path: Path) -> None:
    with open(path, "rb") as h, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for _ in pyc3d.Reader(h).read_frames():
            pass


def main() -> None:
    path = Path(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT
    markers = read_c3d(path)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        raw = ezc3d.c3d(str(path))
        rows = [
            ("C3D read: ours", best(lambda: read_c3d(path))),
            ("C3D read: ezc3d alone (peer)", best(lambda: ezc3d.c3d(str(path)))),
            ("C3D read: py-c3d (peer)", best(lambda: py_c3d_read(path))),
            ("C3D write: ours", best(lambda: write_c3d(tmp / "ours.c3d", markers))),
            ("C3D write: ezc3d alone (peer)", best(lambda: raw.write(str(tmp / "ezc3d.c3d")))),
            ("TRC write: ours", best(lambda: write_trc(tmp / "ours.trc", markers))),
            ("TRC read: ours", best(lambda: read_trc(tmp / "ours.trc"))),
            ("CSV write: ours", best(lambda: write_csv(tmp / "ours.csv", markers))),
            ("CSV read: ours", best(lambda: read_csv(tmp / "ours.csv"))),
        ]
        try:
            import opensim
        except ImportError:
            print("opensim not installed: no TRC peer (pip install -e '.[test]')")
        else:
            table = opensim.TimeSeriesTableVec3(str(tmp / "ours.trc"))
            adapter = opensim.TRCFileAdapter()
            rows += [("TRC write: OpenSim (peer)", best(lambda: adapter.write(table, str(tmp / "os.trc")))),
                     ("TRC read: OpenSim (peer)", best(lambda: opensim.TimeSeriesTableVec3(str(tmp / "os.trc"))))]
    t = dict(rows)
    print(f"{path.name}: {markers.n_markers} markers, {markers.n_frames} frames, "
          f"{markers.meta['analog'].values.shape[1] if 'analog' in markers.meta else 0} analog channels")
    for name, s in rows:
        print(f"{name:32s} {s * 1e3:8.1f} ms")
    print(f"ratio ours/ezc3d: read {t['C3D read: ours'] / t['C3D read: ezc3d alone (peer)']:.2f}x, "
          f"write {t['C3D write: ours'] / t['C3D write: ezc3d alone (peer)']:.2f}x; "
          f"ours/py-c3d read {t['C3D read: ours'] / t['C3D read: py-c3d (peer)']:.2f}x")
    if "TRC write: OpenSim (peer)" in t:
        print(f"ratio ours/OpenSim TRC: write {t['TRC write: ours'] / t['TRC write: OpenSim (peer)']:.2f}x, "
              f"read {t['TRC read: ours'] / t['TRC read: OpenSim (peer)']:.2f}x")


if __name__ == "__main__":
    main()
