"""`mocap-rig calibrate dlt` on a surveyed 3D target rendered by the mock cameras' renderer and found by
the blob detector: focal length and camera centre against the true cameras; the errors a user meets
(too few points, a flat target, millimetres read as metres, a bad number) as one line each; and the
progress bars: drawn on a terminal, silent elsewhere (the library's callbacks: test_wand_scale)."""

from __future__ import annotations

import functools
import io
import json

import numpy as np
import pytest

from host_sdk.cli.main import main
from host_sdk.cli.progress import progress_bar
from host_sdk.io.calibfile import load_calibration
from host_sdk.vision import detect_blobs
from hw_mocks.scene import Scene, StaticMarkers, ring_layout
from hw_mocks.scene_render import render_view

N_POINTS = 40


@functools.lru_cache(maxsize=1)
def surveyed():
    """A 3D target of N_POINTS markers in a 2 x 2 x 1.8 m box, rendered by two ring cameras and detected.
    -> (true cameras, {camera: ((N, 3) m, (N, 2) detected px)})."""
    rng = np.random.default_rng(7)
    X = np.column_stack([rng.uniform(-1, 1, N_POINTS), rng.uniform(-1, 1, N_POINTS), rng.uniform(0.2, 2.0, N_POINTS)])
    scene = Scene([StaticMarkers(X, radius=0.01)])
    cams = ring_layout(8)[:2]
    out = {}
    for cam in cams:
        image, truth = render_view(cam, scene, 0.0, 500e-6, strays=False)
        det = detect_blobs(image, camera=cam.name)
        xy = np.asarray(det.xy, float).reshape(-1, 2)
        # a surveyor names each marker; here the nearest detection within 1 px of the true image does
        d = np.linalg.norm(truth.xy[:, None] - xy[None], axis=2)
        near = np.nanargmin(np.where(np.isfinite(d), d, np.inf), axis=1)
        ok = truth.visible & (d[np.arange(len(X)), near] < 1.0)
        out[cam.name] = (X[ok], xy[near[ok]])
    return cams, out


def write_csv(path, rows_by_camera, scale: float = 1.0, camera_column: bool = True) -> str:
    with open(path, "w") as fh:
        fh.write("camera,x,y,z,u,v\n" if camera_column else "x,y,z,u,v\n")
        for name, (X, uv) in rows_by_camera.items():
            for p, q in zip(X * scale, uv):
                fh.write((f"{name}," if camera_column else "") + ",".join(f"{v:.6f}" for v in (*p, *q)) + "\n")
    return str(path)


def run(capsys, *argv) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_dlt_on_rendered_points_matches_the_cameras(tmp_path, capsys):
    cams, pts = surveyed()
    assert min(len(X) for X, _ in pts.values()) >= 30
    out = tmp_path / "dlt.toml"
    code, text, err = run(capsys, "calibrate", "dlt", write_csv(tmp_path / "p.csv", pts), "--size", "1280x800",
                          "--out", str(out), "--json")
    assert code == 0, err
    js = json.loads(text)
    cal = load_calibration(out, max_age_days=None)
    assert cal.method == "dlt" and sorted(cal.cameras) == sorted(pts)
    for cam in cams:
        got = js["cameras"][cam.name]
        assert abs(got["fx"] / cam.K[0, 0] - 1) < 0.005, (got["fx"], cam.K[0, 0])
        assert abs(got["fy"] / cam.K[1, 1] - 1) < 0.005
        assert 1e3 * np.linalg.norm(np.array(got["centre_m"]) - cam.center) < 5.0
        assert got["rms_px"] < 0.2                                   # the detector's precision, not a misfit
        assert np.allclose(cal.cameras[cam.name].center, got["centre_m"])
    # millimetres are read as millimetres with --units mm, and give the same camera
    code, text, _ = run(capsys, "calibrate", "dlt", write_csv(tmp_path / "mm.csv", pts, 1000.0), "--size", "1280x800",
                        "--units", "mm", "--json")
    assert code == 0
    assert np.allclose(json.loads(text)["cameras"][cams[0].name]["centre_m"], js["cameras"][cams[0].name]["centre_m"],
                       atol=1e-6)


@pytest.mark.parametrize("case,message", [
    ("five", r"camera cam0: DLT needs at least 6 known points \(11 unknowns\); got 5"),
    ("flat", r"camera cam0: DLT points are coplanar"),
    ("mm", r"the points span \d+ m, more than any capture volume; .*give --units mm"),
    ("text", r"line 3: u = 'abc' is not a finite number"),
    ("columns", r"needs a header with columns x, y, z, u, v"),
    ("outside", r"lie outside the 1280x800 image"),
])
def test_dlt_input_errors_are_one_line(tmp_path, capsys, case, message):
    cams, pts = surveyed()
    X, uv = pts[cams[0].name]
    name = {"cam0": (X, uv)}
    path = tmp_path / "p.csv"
    if case == "five":
        write_csv(path, {"cam0": (X[:5], uv[:5])})
    elif case == "flat":
        flat = X.copy()
        flat[:, 2] = 1.0
        write_csv(path, {"cam0": (flat, cams[0].project(flat))}, camera_column=False)
    elif case == "mm":
        write_csv(path, name, 1000.0)
    elif case == "text":
        write_csv(path, name)
        lines = path.read_text().splitlines()
        lines[2] = ",".join(lines[2].split(",")[:4] + ["abc"] + lines[2].split(",")[5:])
        path.write_text("\n".join(lines) + "\n")
    elif case == "columns":
        path.write_text("a,b,c\n1,2,3\n")
    elif case == "outside":
        write_csv(path, {"cam0": (X, uv * 2)})
    code, out, err = run(capsys, "calibrate", "dlt", str(path), "--size", "1280x800")
    assert code == 1 and not out
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert err.startswith("mocap-rig: error: ") and __import__("re").search(message, err), err


def test_progress_bar_draws_on_a_terminal_only():
    class Tty(io.StringIO):
        def isatty(self):
            return True

    tty, pipe = Tty(), io.StringIO()
    for stream in (tty, pipe):
        with progress_bar("wand", stream=stream) as progress:
            for i in range(3):
                progress("labelling the wand", i + 1, 3)
    assert "wand: labelling the wand" in tty.getvalue() and "3/3" in tty.getvalue()
    assert pipe.getvalue() == ""
