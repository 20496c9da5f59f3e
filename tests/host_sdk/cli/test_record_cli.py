"""`mocap-rig record` and `take info`: a take from the simulated rig and from a rig file; clear errors."""

import json
import shutil
import signal
import subprocess
import sys
import time

import pytest

from host_sdk.cli.main import main
from host_sdk.io.rigfile import CameraEntry, RigFile
from host_sdk.io.take import Take
from hw_mocks.rig import SimRig

CLI = [shutil.which("mocap-rig")] if shutil.which("mocap-rig") else [sys.executable, "-m", "host_sdk.cli.main"]


def info_json(capsys, path):
    capsys.readouterr()
    assert main(["take", "info", str(path), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_record_sim_then_take_info(tmp_path, capsys):
    out = tmp_path / "a.take"
    code = main(["record", "--rig", "sim:cameras=3,rate=240", "--seconds", "1.5", "--out", str(out),
                 "--fault", "drop:cam=1,rate=0.1", "--json"])
    stats = json.loads(capsys.readouterr().out)
    assert code == 0 and stats["framesets"] == 360 and stats["strobes"] == 360
    info = info_json(capsys, out)
    assert info["framesets"] == 360 and list(info["cameras"]) == ["cam0", "cam1", "cam2"]
    assert info["complete_framesets"] == stats["complete_framesets"] < 360  # cam1 drops 10 %
    assert info["cameras"]["cam1"]["missing"] == stats["cameras"]["cam1"]["dropped_device"] > 0
    assert info["cameras"]["cam0"]["frames"] == 360 and info["cameras"]["cam0"]["missing"] == 0
    assert not info["truncated"] and info["ended_cleanly"] and info["rig"]["sim"] == "sim:cameras=3,rate=240"
    assert info["duration_s"] == pytest.approx(359 / 240, abs=1e-3)
    assert main(["take", "info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "360 framesets" in text and "ended cleanly" in text and "cam1" in text


def test_record_from_a_rig_file_names_cameras_as_the_file_does(tmp_path, capsys):
    with SimRig(cameras=2, rate=240, seed=1) as sim:
        rig = tmp_path / "rig.toml"
        # The sim rig's board is a real pty: the rig file opens it as it would a USB CDC board.
        RigFile(sim.board_url, [CameraEntry("left", "sim://cam0", (160, 24), 400.0),
                                CameraEntry("right", "sim://cam1")], rate_hz=240.0, name="bench").save(rig)
        code = main(["record", "--rig", str(rig), "--seconds", "1", "--out", str(tmp_path / "b.take"), "--json"])
        assert code == 0, capsys.readouterr().err
        assert sim.camera("cam0").sim.exposure_us == 400.0  # the file's exposure reached the camera
    take = Take.open(tmp_path / "b.take")
    assert take.cameras == ["left", "right"] and take.rig["name"] == "bench"
    fss = list(take.framesets())
    assert len(fss) == 240 and all(set(fs.frames) == {"left", "right"} for fs in fss)
    assert all(f.camera == n for fs in fss for n, f in fs.frames.items())


@pytest.mark.parametrize("argv, message", [
    (["record", "--rig", "{d}/none.toml", "--seconds", "1", "--out", "{d}/x.take"], "does not exist"),
    (["record", "--rig", "{d}/bad.toml", "--seconds", "1", "--out", "{d}/x.take"], "bad.toml: version: is 7"),
    (["record", "--rig", "{d}/bad.toml", "--seconds", "1", "--out", "{d}/x.take", "--cameras", "3"],
     "--cameras apply to the simulated rig"),
    (["record", "--rig", "sim", "--seconds", "0", "--out", "{d}/x.take"], "--seconds must be a positive"),
    (["record", "--rig", "sim", "--seconds", "inf", "--out", "{d}/x.take"], "--seconds must be a positive, finite"),
    (["record", "--rig", "sim", "--seconds", "nan", "--out", "{d}/x.take"], "--seconds must be a positive, finite"),
    (["record", "--rig", "sim", "--seconds", "1", "--rate", "0", "--out", "{d}/x.take"], "--rate 0: below the board's"),
    (["record", "--rig", "sim", "--seconds", "1", "--deadline", "-1", "--out", "{d}/x.take"], "--deadline must be"),
    (["record", "--rig", "sim", "--seconds", "1", "--deadline", "0", "--out", "{d}/x.take"], "--deadline must be"),
    (["record", "--rig", "sim", "--seconds", "1", "--sync-every", "0", "--out", "{d}/x.take"],
     "--sync-every must be at least 1"),
    (["record", "--rig", "sim", "--seconds", "1", "--sync-ms", "-5", "--out", "{d}/x.take"], "--sync-ms must be"),
    (["record", "--rig", "sim", "--seconds", "1", "--out", "{d}/missing/x.take"], "missing does not exist; create it"),
    (["take", "info", "{d}"], "is a directory; give the path of a take file"),
    (["take", "info", "{d}/exists.take"], "is an empty file: nothing was recorded"),
    (["sync-test", "--rig", "sim", "--seconds", "inf"], "--seconds must be a positive, finite"),
    (["sync-test", "--rig", "sim", "--rate", "0"], "--rate 0: below the board's"),
    (["record", "--rig", "{d}/bad.toml", "--seconds", "1", "--out", "{d}/x.take", "--seed", "0"],
     "--seed apply to the simulated rig"),
    (["record", "--rig", "sim", "--cameras", "0", "--seconds", "1", "--out", "{d}/x.take"],
     "--cameras must be at least 1"),
    (["sim", "intrinsics", "--cameras", "0", "--out", "{d}/x.take"], "--cameras must be at least 1"),
    (["record", "--rig", "{d}/simcams.toml", "--seconds", "1", "--out", "{d}/x.take"],
     "sim://cam0: no simulated rig is running in this process, and a rig file cannot start one; open the "
     "simulated rig whole instead"),
    (["record", "--rig", "sim", "--seconds", "1", "--out", "{d}/x.take", "--detect", "no_such_mod:f"],
     "--detect: cannot import no_such_mod"),
    (["record", "--rig", "sim", "--seconds", "1", "--out", "{d}/kept.take"], "already exists"),
    (["take", "info", "{d}/bad.toml"], "not a mocap-rig take"),
    (["sync-test", "--rig", "{d}/bad.toml"], "bad.toml: version: is 7"),
])
def test_bad_input_is_one_line(tmp_path, capsys, argv, message):
    (tmp_path / "bad.toml").write_text('version = 7\n[board]\nurl = "sim://"\n')
    (tmp_path / "exists.take").write_bytes(b"")
    (tmp_path / "kept.take").write_bytes(b"MRTAKE")  # not empty: never recorded over
    RigFile("sim://", [CameraEntry("left", "sim://cam0")], rate_hz=240.0).save(tmp_path / "simcams.toml")
    assert main([a.format(d=tmp_path) for a in argv]) == 1
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x.take").exists()  # nothing left behind


@pytest.mark.parametrize("detect", ["os:getcwd", "record_bad_detector:unequal"])
def test_a_detector_that_fails_on_every_frame_fails_the_record(tmp_path, capsys, monkeypatch, detect):
    (tmp_path / "record_bad_detector.py").write_text(
        "import numpy as np\nfrom sync.types import Detections\n\n\n"
        "def unequal(frame):\n"
        "    return Detections(frame.camera, frame.seq, np.zeros((1, 2)), np.ones(2), np.ones(1), np.ones(1),"
        " np.zeros(1, np.uint8))\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    out = tmp_path / "e.take"
    code = main(["record", "--rig", "sim:cameras=2,rate=240", "--seconds", "0.5", "--out", str(out),
                 "--detect", detect, "--json"])
    captured = capsys.readouterr()
    stats = json.loads(captured.out)
    assert code == 1 and "--detect failed on every frame of cam0" in captured.err and "Traceback" not in captured.err
    assert all(c["detect_errors"] == c["delivered"] > 0 for c in stats["cameras"].values())
    info = info_json(capsys, out)  # no crash: the take has every frameset, and ended cleanly
    assert info["ended_cleanly"] and info["framesets"] == 120


def test_record_shorter_than_the_associators_lock_places_every_frame(tmp_path, capsys):
    out = tmp_path / "s.take"
    code = main(["record", "--rig", "sim:cameras=3,rate=30", "--seconds", "1", "--out", str(out), "--json"])
    stats = json.loads(capsys.readouterr().out)
    assert code == 0 and stats["framesets"] == stats["complete_framesets"] == 30
    assert all(c["placed"] == 30 and c["late"] == 0 for c in stats["cameras"].values())
    info = info_json(capsys, out)
    assert info["complete_framesets"] == 30 and all(c["frames"] == 30 for c in info["cameras"].values())


def test_record_with_detection_and_raw_frames(tmp_path, capsys):
    out = tmp_path / "d.take"
    assert main(["record", "--rig", "sim:cameras=2,rate=120", "--seconds", "1", "--out", str(out),
                 "--detect", "--raw", "--json"]) == 0
    fss = list(Take.open(out).framesets())
    assert len(fss) == 120
    for fs in fss:
        assert fs.detections.keys() == fs.frames.keys()
        for n, f in fs.frames.items():
            assert f.image.shape == (24, 160) and fs.detections[n].seq == f.seq
    # The simulated cameras see the LED timecode panel: its lit LEDs are the blobs found.
    assert sum(len(d.xy) for fs in fss for d in fs.detections.values()) > 120


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])  # SIGTERM ends a take as Ctrl-C does
def test_ctrl_c_stops_the_recording_and_flushes_the_take(tmp_path, sig):
    out, log = tmp_path / "c.take", tmp_path / "c.log"
    with open(log, "w") as err:
        proc = subprocess.Popen([*CLI, "-v", "record", "--rig", "sim:cameras=2,rate=240", "--seconds", "60",
                                 "--out", str(out), "--json"], stdout=subprocess.PIPE, stderr=err, text=True)
    try:
        deadline = time.monotonic() + 30
        while "records synced" not in log.read_text() or Take.open(out).records < 300:
            assert time.monotonic() < deadline and proc.poll() is None, log.read_text()[-2000:]
            time.sleep(0.05)
        proc.send_signal(sig)
        stdout, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, log.read_text()[-2000:]
    stats = json.loads(stdout)
    assert stats["interrupted"] is True
    take = Take.open(out)
    assert take.ended_cleanly and not take.truncated and take.stats["interrupted"] is True
    seqs = [fs.strobe.seq for fs in take.framesets()]
    assert seqs == list(range(len(seqs))) == list(range(stats["framesets"])) and len(seqs) >= 100
    assert len(take.strobes) == len(seqs)  # every strobe sent before the stop has its frameset
