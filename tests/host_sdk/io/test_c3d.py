"""C3D: what we write reads back the same in ezc3d and in the independent py-c3d; the
Qualisys trial round-trips; damaged files give one C3dError naming the file."""

import warnings

import c3d as pyc3d
import ezc3d
import numpy as np
import pytest

from host_sdk.io.c3d import AnalogChannels, C3dError, read_c3d, write_c3d
from host_sdk.markers import Markers3D

RATE = 240.0
FIRST = 37  # counted from 0; the file's header says 38


def _markers(F=60, seed=3):
    rng = np.random.default_rng(seed)
    labels = ["LFHD", "RFHD", "L_IAS", "*3"]
    M = len(labels)
    t = np.arange(F)[:, None, None] / RATE
    xyz = rng.uniform(-2.0, 2.0, (1, M, 3)) + 0.3 * np.sin(2 * np.pi * t * rng.uniform(0.5, 2, (1, M, 3)))
    xyz[:, :, 2] = np.abs(xyz[:, :, 2]) + 0.05
    residual = rng.uniform(0.1e-3, 2.5e-3, (F, M))
    cameras = rng.integers(1, 128, (F, M)).astype(np.uint64)
    filled = np.zeros((F, M), bool)
    filled[20:25, 1] = True                      # a filled stretch: residual and cameras mean nothing
    residual[filled] = np.nan
    cameras[filled] = 0
    xyz[5:9, 0] = np.nan                         # gaps
    xyz[40:, 3] = np.nan
    residual[np.isnan(xyz[..., 0])] = np.nan
    cameras[np.isnan(xyz[..., 0])] = 0
    return Markers3D(labels, xyz, RATE, FIRST, residual, cameras, filled)


@pytest.fixture
def written(tmp_path):
    m = _markers()
    path = tmp_path / "take.c3d"
    write_c3d(path, m)
    return m, path


def _py_c3d_frames(path):
    with open(path, "rb") as h, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "No analog data found in file"
        reader = pyc3d.Reader(h)
        frames = [(i, p.copy(), a.copy()) for i, p, a in reader.read_frames()]
        return reader, frames


def test_ezc3d_reads_what_we_write(written):
    m, path = written
    c = ezc3d.c3d(str(path))
    assert [s.strip() for s in c["parameters"]["POINT"]["LABELS"]["value"]] == m.labels
    assert c["parameters"]["POINT"]["RATE"]["value"][0] == RATE
    assert c["parameters"]["POINT"]["UNITS"]["value"] == ["mm"]
    assert c["header"]["points"]["first_frame"] == FIRST
    pts = c["data"]["points"][:3].transpose(2, 1, 0)
    assert pts.shape == (m.n_frames, m.n_markers, 3)
    seen = m.visible()
    np.testing.assert_allclose(pts[seen], m.xyz[seen] * 1000, atol=1e-3)
    assert np.isnan(pts[~seen]).all()


def test_py_c3d_reads_what_we_write_including_the_residual_word(written):
    m, path = written
    reader, frames = _py_c3d_frames(path)
    assert [s.strip() for s in reader.point_labels] == m.labels
    assert reader.point_rate == RATE
    assert reader.first_frame == FIRST + 1 and len(frames) == m.n_frames
    scale = abs(reader.point_scale)
    p = np.stack([f[1] for f in frames])                        # (F, M, 5): x y z residual cameras
    seen = m.visible()
    np.testing.assert_allclose(p[..., :3][seen], m.xyz[seen] * 1000, atol=1e-3)
    assert (p[..., 3][~seen] == -1).all()
    measured = seen & ~m.filled
    np.testing.assert_allclose(p[..., 3][measured], m.residual[measured] * 1000, atol=scale / 2 + 1e-6)
    assert (p[..., 4][measured] == m.cameras[measured]).all()
    assert (p[..., 3][m.filled] == 0).all() and (p[..., 4][m.filled] == 0).all()


def test_our_reader_round_trips_everything(written):
    m, path = written
    back = read_c3d(path)
    assert back.labels == m.labels and back.rate_hz == RATE and back.first_frame == FIRST
    assert back.n_frames == m.n_frames
    np.testing.assert_array_equal(back.visible(), m.visible())
    seen = m.visible()
    np.testing.assert_allclose(back.xyz[seen], m.xyz[seen], atol=1e-6)
    np.testing.assert_array_equal(back.filled, m.filled)
    np.testing.assert_array_equal(back.cameras, m.cameras)
    measured = seen & ~m.filled
    # The residual byte counts |POINT:SCALE| steps: the quantisation is half a step.
    step_m = abs(ezc3d.c3d(str(path))["parameters"]["POINT"]["SCALE"]["value"][0]) / 1000
    assert step_m < 0.1e-3
    np.testing.assert_allclose(back.residual[measured], m.residual[measured], atol=step_m / 2 + 1e-9)
    assert np.isnan(back.residual[~measured]).all()


def test_cameras_past_the_seventh_are_dropped_with_a_warning(tmp_path, caplog):
    m = _markers()
    m.cameras[m.visible() & ~m.filled] |= np.uint64(1 << 9)
    write_c3d(tmp_path / "x.c3d", m)
    assert "beyond the seventh" in caplog.text
    back = read_c3d(tmp_path / "x.c3d")
    assert (back.cameras == (m.cameras & np.uint64(0x7F))).all()


def test_large_residuals_stay_measured(tmp_path):
    m = _markers()
    m.residual[m.visible() & ~m.filled] = 0.040         # 40 mm: past 255 x (coordinates / 32000)
    write_c3d(tmp_path / "x.c3d", m)
    back = read_c3d(tmp_path / "x.c3d")
    measured = m.visible() & ~m.filled
    np.testing.assert_allclose(back.residual[measured], 0.040, rtol=0.01)


def test_analog_channels_pass_through(tmp_path):
    m = _markers(F=30)
    S = 30 * 10
    values = np.stack([np.sin(np.arange(S) / 7.0), np.linspace(-1, 1, S), np.zeros(S)], axis=1)
    analog = AnalogChannels(["Fx", "Fy", "EMG1"], values, RATE * 10, ["N", "N", "V"])
    write_c3d(tmp_path / "a.c3d", m, analog)
    back = read_c3d(tmp_path / "a.c3d").meta["analog"]
    assert back.labels == analog.labels and back.units == analog.units and back.rate_hz == RATE * 10
    np.testing.assert_allclose(back.values, values, atol=1e-6)
    reader, frames = _py_c3d_frames(tmp_path / "a.c3d")
    assert reader.analog_rate == RATE * 10
    np.testing.assert_allclose(np.concatenate([a.T for _, _, a in frames]), values, atol=1e-6)


def test_analog_that_does_not_fit_the_frames_is_refused(tmp_path):
    m = _markers(F=30)
    for samples in (301, 600):  # not whole frames; whole frames but twice the markers' span
        analog = AnalogChannels(["Fx"], np.zeros((samples, 1)), RATE * 10)
        with pytest.raises(C3dError, match=f"{samples} analog samples at 2400 Hz do not span the 30 marker frames"):
            write_c3d(tmp_path / "a.c3d", m, analog)
    assert not (tmp_path / "a.c3d").exists()
    # Markers cropped with frames() keep the whole trial's analog in meta: refused, not misaligned.
    with pytest.raises(C3dError, match="do not span"):
        write_c3d(tmp_path / "a.c3d", m.frames(0, 15), AnalogChannels(["Fx"], np.zeros((300, 1)), RATE * 10))


# Published values: /work/shared/data/README.md (55 markers in mm, 340 frames at 200 Hz, no
# gaps, 69 analog channels at 2000 Hz, first/last frame 704/1043 from 0, 705/1044 in py-c3d).
@pytest.fixture
def qualisys(shared_data):
    return shared_data / "c3d" / "ezc3d_Qualisys.c3d"


def test_qualisys_published_values(qualisys):
    m = read_c3d(qualisys)
    assert (m.n_markers, m.n_frames, m.rate_hz, m.first_frame) == (55, 340, 200.0, 704)
    assert {"L_FCC", "R_FCC", "L_FM1", "R_FM5", "L_FAL"} <= set(m.labels)
    assert m.visible().all()
    analog = m.meta["analog"]
    assert analog.values.shape == (3400, 69) and analog.rate_hz == 2000.0
    # Feet on the floor in millimetres: heel markers a few cm up, not metres, not microns.
    assert 0.01 < np.median(m.xyz[:, m.index("L_FCC"), 2]) < 0.15


def test_qualisys_round_trips(qualisys, tmp_path):
    m = read_c3d(qualisys)
    write_c3d(tmp_path / "q.c3d", m)
    back = read_c3d(tmp_path / "q.c3d")
    assert back.labels == m.labels and back.rate_hz == m.rate_hz and back.first_frame == m.first_frame
    np.testing.assert_array_equal(back.visible(), m.visible())
    np.testing.assert_allclose(back.xyz, m.xyz, atol=1e-6)
    np.testing.assert_array_equal(back.filled, m.filled)
    np.testing.assert_allclose(back.residual, m.residual, atol=1e-7, equal_nan=True)
    np.testing.assert_allclose(back.meta["analog"].values, m.meta["analog"].values, atol=1e-6)
    orig, ours = ezc3d.c3d(str(qualisys)), ezc3d.c3d(str(tmp_path / "q.c3d"))
    for name, p in orig["parameters"]["FORCE_PLATFORM"].items():
        if name != "__METADATA__":
            np.testing.assert_array_equal(np.asarray(ours["parameters"]["FORCE_PLATFORM"][name]["value"]),
                                          np.asarray(p["value"]), err_msg=name)
    # py-c3d, independently, reads the rewritten residual words as it reads Qualisys' own.
    r0, f0 = _py_c3d_frames(qualisys)
    r1, f1 = _py_c3d_frames(tmp_path / "q.c3d")
    assert (r1.first_frame, r1.last_frame) == (705, 1044) == (r0.first_frame, r0.last_frame)
    np.testing.assert_allclose(np.stack([p for _, p, _ in f1]), np.stack([p for _, p, _ in f0]), atol=1e-3)


def test_the_written_file_replaces_nothing_half_way(tmp_path, monkeypatch):
    # The file appears whole or not at all: a failure while writing leaves no partial file.
    path = tmp_path / "x.c3d"
    path.write_bytes(b"old")
    m = _markers()
    import host_sdk.io.c3d as mod

    def boom(*a, **k):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(mod, "_encode_fourth_words", boom)
    with pytest.raises(OSError):
        write_c3d(path, m)
    assert path.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["x.c3d"]


@pytest.mark.parametrize("cut", [0, 1, 300, 600, 1500, 3000, -600])
def test_truncated_c3d_is_one_error_naming_the_file(written, cut, tmp_path):
    _, path = written
    raw = path.read_bytes()
    assert len(raw) > 3000
    bad = tmp_path / "cut.c3d"
    bad.write_bytes(raw[:cut])
    with pytest.raises(C3dError) as e:
        read_c3d(bad)
    msg = str(e.value)
    assert str(bad) in msg and "\n" not in msg
    assert any(w in msg for w in ("truncated", "not a C3D"))


def test_truncated_qualisys_is_caught(qualisys, tmp_path):
    raw = qualisys.read_bytes()
    data_end = (29 - 1) * 512 + 340 * 4 * (4 * 55 + 69 * 10)  # DATA_START block 29; points and analogs
    for cut in (20_000, len(raw) // 2, data_end - 4):
        bad = tmp_path / "q.c3d"
        bad.write_bytes(raw[:cut])
        with pytest.raises(C3dError, match="truncated"):
            read_c3d(bad)
    # Only the last block's padding lost: every sample is there, and it reads.
    bad.write_bytes(raw[:data_end])
    assert read_c3d(bad).n_frames == 340


def test_not_a_c3d(tmp_path):
    bad = tmp_path / "x.c3d"
    bad.write_text("PathFileType\t4\t(X/Y/Z)\n" * 40)
    with pytest.raises(C3dError, match="not a C3D file"):
        read_c3d(bad)
    with pytest.raises(C3dError, match="cannot read C3D file"):
        read_c3d(tmp_path / "absent.c3d")


def test_byte_flips_give_c3d_errors_or_a_valid_read(written, tmp_path):
    _, path = written
    raw = path.read_bytes()
    rng = np.random.default_rng(7)
    outcomes = {"read": 0, "error": 0}
    for k in range(40):
        b = bytearray(raw)
        lo, hi = (0, 512) if k < 10 else (512, len(raw))
        for _ in range(3):
            b[int(rng.integers(lo, hi))] ^= int(rng.integers(1, 256))
        bad = tmp_path / "flip.c3d"
        bad.write_bytes(bytes(b))
        try:
            m = read_c3d(bad)
        except C3dError as e:
            assert str(bad) in str(e) and "\n" not in str(e)
            outcomes["error"] += 1
        else:
            assert m.xyz.shape[2] == 3 and not np.isinf(m.xyz).any()
            outcomes["read"] += 1
    assert sum(outcomes.values()) == 40


_FUZZ_CHILD = """
import sys, numpy as np
from host_sdk.io.c3d import read_c3d, C3dError
src, out, seed, n, lo, hi = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5]), int(sys.argv[6])
raw = open(src, 'rb').read()
for k in range(n):
    rng = np.random.default_rng([seed, k])
    b = bytearray(raw)
    for _ in range(int(rng.integers(1, 4))):
        b[int(rng.integers(lo, min(hi, len(b))))] ^= int(rng.integers(1, 256))
    open(out, 'wb').write(b)
    print(k, flush=True)
    try:
        read_c3d(out)
    except C3dError:
        pass
"""


@pytest.mark.long
@pytest.mark.parametrize("which, lo, hi", [("ours", 0, 1536), ("ours", 1536, 10**9), ("qualisys", 512, 14848)])
def test_c3d_byte_flip_soak_never_crashes_the_reader(which, lo, hi, qualisys, tmp_path):
    # In a child process: a flip that crashed ezc3d (it trusts the parameter records' sizes)
    # would kill it, and the last case it printed names the flip.
    import subprocess
    import sys

    src = qualisys
    if which == "ours":
        src = tmp_path / "ours.c3d"
        write_c3d(src, _markers())
    r = subprocess.run([sys.executable, "-c", _FUZZ_CHILD, str(src), str(tmp_path / "f.c3d"), "11", "400",
                        str(lo), str(hi)], capture_output=True, text=True, timeout=1800)
    last = r.stdout.split()[-1] if r.stdout.split() else "none"
    assert r.returncode == 0, f"case {last} ended the reader with {r.returncode}: {r.stderr[-500:]}"
