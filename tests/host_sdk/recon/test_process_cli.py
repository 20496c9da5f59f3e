"""`mocap-rig process` on a take of the rendered walk, and its one-line errors for bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from recon_data import WALK_RATE
from host_sdk.cli.main import main
from host_sdk.geometry.calibration import Calibration
from host_sdk.geometry.camera import CameraModel
from host_sdk.io.c3d import read_c3d
from host_sdk.io.calibfile import save_calibration
from host_sdk.recon import load_markers_npz
from test_wand import write_take


@pytest.fixture(scope="module")
def files(tmp_path_factory, world, walk):
    _, solved = world
    cams, _, times, dets, _ = walk
    d = tmp_path_factory.mktemp("process")
    take = write_take(d / "walk.take", cams, dets, times)
    cal = d / "world.toml"
    save_calibration(Calibration({c.name: c for c in solved}, method="wand"), cal)
    return d, take, str(cal)


def run(capsys, *argv) -> tuple[int, str, str]:
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def test_process_writes_labelled_markers_and_a_json_summary(files, walk, capsys):
    d, take, cal = files
    _, scene, _, _, truths = walk
    out = d / "walk.npz"
    rc, so, _ = run(capsys, "process", take, "--calibration", cal, "--out", str(out), "--json")
    assert rc == 0
    js = json.loads(so)
    for key in ("frames", "markers", "labelled_fraction", "gaps_filled", "mean_residual_mm", "ghosts"):
        assert key in js
    assert js["frames"] == len(truths) and js["markers"] == 39
    assert js["labelled_fraction"] >= 0.999
    assert 0 < js["mean_residual_mm"] < 0.5
    m = load_markers_npz(out)
    assert m.labels[:39] == scene.labels and m.rate_hz == pytest.approx(WALK_RATE, rel=1e-3)
    X = np.stack([tr[0].xyz for tr in truths])
    err = np.linalg.norm(m.xyz[:, :39] - X, axis=2)
    assert np.nanmax(err) < 0.003 and np.isfinite(err).mean() > 0.99
    measured = ~m.filled[:, :39] & m.visible()[:, :39]
    assert np.all(m.cameras[:, :39][measured] != 0)


def test_process_writes_c3d_that_reads_back(files, walk, capsys):
    """--out .c3d (host_sdk.io.c3d, millimetres), smoothed at 20 Hz: the labels and positions read back."""
    d, take, cal = files
    _, scene, _, _, truths = walk
    rc, so, _ = run(capsys, "process", take, "--calibration", cal, "--out", str(d / "walk.c3d"), "--cutoff", "20",
                    "--json")
    assert rc == 0 and json.loads(so)["frames"] == len(truths)
    m = read_c3d(d / "walk.c3d")
    assert m.labels[:39] == scene.labels
    X = np.stack([tr[0].xyz for tr in truths])
    err = np.linalg.norm(m.xyz[:, :39] - X, axis=2)
    assert np.nanmedian(err) < 5e-4 and np.nanmax(err) < 0.005


def test_bad_input_gets_one_line_saying_what_to_do(files, walk, tmp_path, capsys):
    d, take, cal = files
    cams, _, times, dets, _ = walk
    # a calibration of other cameras
    other = tmp_path / "other.toml"
    save_calibration(Calibration({f"x{c.name}": CameraModel(f"x{c.name}", c.size, c.K, c.dist, c.R, c.t)
                                  for c in cams}, method="wand"), other)
    rc, _, err = run(capsys, "process", take, "--calibration", str(other), "--out", str(tmp_path / "o.npz"))
    assert rc == 1 and err.count("\n") == 1 and "Traceback" not in err
    assert "has no camera cam0" in err and "give the calibration made for this rig" in err
    # a take recorded without --detect
    bare = write_take(tmp_path / "bare.take", cams, [{} for _ in dets[:20]], times[:20])
    rc, _, err = run(capsys, "process", bare, "--calibration", cal, "--out", str(tmp_path / "o.npz"))
    assert rc == 1 and err.count("\n") == 1 and "no 2D detections" in err and "--detect" in err
    # a marker set whose markers this subject does not wear
    ms = tmp_path / "wand.toml"
    ms.write_text('version = 1\nname = "far"\n[[segments]]\nname = "rod"\nparent = ""\njoint = [0, 0, 0]\n'
                  + "".join(f'[[markers]]\nname = "W{i}"\nsegment = "rod"\nposition = [{1.5 * i}, 0, 0]\n'
                            for i in range(3)))
    rc, _, err = run(capsys, "process", take, "--calibration", cal, "--markerset", str(ms), "--out",
                     str(tmp_path / "o.npz"))
    assert rc == 1 and err.count("\n") == 1 and "none of its 3 markers" in err and "--markerset" in err
    assert not (tmp_path / "o.npz").exists()  # nothing half-written
    # malformed marker set, missing file, wrong output name
    ms.write_text("version = 1\n[[markers]\n")
    rc, _, err = run(capsys, "process", take, "--calibration", cal, "--markerset", str(ms), "--out", str(tmp_path / "o.npz"))
    assert rc == 1 and "not valid TOML" in err
    rc, _, err = run(capsys, "process", take, "--calibration", cal, "--markerset", str(tmp_path / "nope.toml"),
                     "--out", str(tmp_path / "o.npz"))
    assert rc == 1 and "no such file" in err and "plug-in-gait-39" in err
    rc, _, err = run(capsys, "process", take, "--calibration", cal, "--out", str(tmp_path / "o.bvh"))
    assert rc == 1 and ".c3d" in err and ".npz" in err


@pytest.mark.parametrize("value", ["0", "-1", "nan", "0.01", "3"])
def test_outlier_px_out_of_range_is_one_line(value, tmp_path, capsys):
    rc, _, err = run(capsys, "process", str(tmp_path / "t.take"), "--calibration", str(tmp_path / "c.toml"),
                     "--out", str(tmp_path / "o.npz"), "--outlier-px", value)
    assert rc == 1 and err.count("\n") == 1 and "Traceback" not in err
    assert f"--outlier-px must be 0.05 to 2.5 pixels, got {float(value)}" in err


def test_outlier_px_reaches_the_triangulation(files, capsys):
    """A looser leave-one-out threshold keeps views the default drops: more cameras per point and
    a larger mean residual, from the same take; --cutoff-hz is --cutoff."""
    d, take, cal = files
    seen = {}
    for px in ("0.25", "2.5"):
        out = d / f"loo-{px}.npz"
        rc, so, _ = run(capsys, "process", take, "--calibration", cal, "--out", str(out), "--outlier-px", px,
                        "--cutoff-hz", "30", "--json")
        assert rc == 0
        m = load_markers_npz(out)
        measured = ~m.filled & m.visible()
        views = np.vectorize(lambda b: bin(int(b)).count("1"))(m.cameras[measured])
        seen[px] = (views.sum(), json.loads(so)["mean_residual_mm"])
    assert seen["2.5"][0] > seen["0.25"][0]
    assert seen["2.5"][1] > seen["0.25"][1]


def test_a_cutoff_at_or_above_half_the_rate_stops_before_the_work(files, capsys, monkeypatch):
    d, take, cal = files
    import host_sdk.recon.offline as offline

    def never(*a, **k):
        raise AssertionError("the take was processed before the cut-off was checked")

    monkeypatch.setattr(offline, "process_framesets", never)
    rc, _, err = run(capsys, "process", take, "--calibration", cal, "--out", str(d / "x.npz"), "--cutoff-hz", "5000")
    assert rc == 1 and err.count("\n") == 1 and "below half the frame rate" in err
