"""`mocap-rig live --rig sim` read by Qualisys' own client (qtm-rt), as a QTM user would read it.

The simulated rig renders in real time: a few cameras at a low rate keep it within a small
machine's reach.
"""

from __future__ import annotations

import asyncio
import json
import os
import re
import signal
import socket
import struct
import subprocess
import sys
import time
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import qtm_rt

from host_sdk.recon.markerset import load_markerset
from hw_mocks.scene import Scene

RATE, SECONDS, CAMERAS = 30.0, 10.0, 4
EXPOSURE_S = 500e-6  # the simulated rig's exposure
CLI = [sys.executable, "-c", "import sys; from host_sdk.cli.main import main; sys.exit(main())"]


def _start(*args: str) -> tuple[subprocess.Popen, int]:
    proc = subprocess.Popen([*CLI, "live", "--serve", "127.0.0.1:0", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    line = proc.stderr.readline()
    m = re.search(r"on 127\.0\.0\.1:(\d+)", line)
    if m is None:
        proc.kill()
        raise AssertionError(f"no serving line: {line!r} {proc.stderr.read()}")
    return proc, int(m.group(1))


def world_calibration(tmp_path, cameras: int):
    """The simulated rig's calibration in the world (its true intrinsics and poses), written as a user would."""
    cal = tmp_path / "world.toml"
    subprocess.run([*CLI, "sim", "intrinsics", "--rig", f"sim:cameras={cameras}", "--poses", "--out", str(cal)],
                   check=True, capture_output=True, timeout=60)
    return cal


# 180 frames (6 s) of queue per client: a reader held up for a few seconds by a busy machine loses
# nothing, while the stalled client, which takes 300 frames minus what its buffers hold, must lose some.


def _stalled_client(port: int) -> socket.socket:
    """Asks for every frame, then never reads: a window of 4 kB fills at once."""
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.connect(("127.0.0.1", port))
    cmd = b"StreamFrames AllFrames 3D\0"
    s.sendall(struct.pack("<II", 8 + len(cmd), 1) + cmd)
    return s


async def _client(port: int, frames: int, labels_out: list) -> list:
    for _ in range(100):  # the server answers as soon as it listens; retry while it comes up
        conn = await qtm_rt.connect("127.0.0.1", port=port, version="1.25", timeout=10)
        if conn is not None:
            break
        await asyncio.sleep(0.1)
    xml = ET.fromstring(await conn.get_parameters(["3d"]))
    labels_out.append([e.text for e in xml.findall("./The_3D/Label/Name")])
    got, done = [], asyncio.get_running_loop().create_future()

    def on_packet(p):
        _, markers = p.get_3d_markers()
        got.append((p.framenumber, p.timestamp, np.array([[m.x, m.y, m.z] for m in markers])))
        if p.framenumber >= frames - 1 and not done.done():
            done.set_result(None)

    await conn.stream_frames(frames="allframes", components=["3d"], on_packet=on_packet)
    await asyncio.wait_for(done, 120)
    await conn.stream_frames_stop()
    conn.disconnect()
    return got


def _reprocess(take_path, calibration_path) -> dict:
    """The take's framesets through the same reconstruction, offline: {frame: (39, 3) mm}."""
    from host_sdk.cli.live import LiveMarkers
    from host_sdk.io.calibfile import load_calibration
    from host_sdk.io.take import Take
    from host_sdk.recon import Reconstructor

    take = Take.open(take_path)
    cal = load_calibration(calibration_path)
    live = LiveMarkers(Reconstructor([cal.cameras[n] for n in take.cameras], "plug-in-gait-39", rate_hz=RATE))
    return {fs.strobe.seq: 1e3 * live(fs).xyz[0, :39] for fs in take.framesets(images=False)}


def test_live_sim_stream_read_by_qtm_rt_two_clients_and_a_stalled_one(tmp_path):
    frames = round(RATE * SECONDS)
    cal = world_calibration(tmp_path, CAMERAS)
    take = tmp_path / "live.take"
    t_start_us = time.monotonic_ns() / 1e3
    proc, port = _start("--rig", "sim", "--cameras", str(CAMERAS), "--rate", str(RATE), "--seconds", str(SECONDS),
                        "--calibration", str(cal), "--take", str(take), "--wait-clients", "3", "--queue", "180",
                        "--json")
    stalled = None
    try:
        async def main():
            labels = []
            a = asyncio.create_task(_client(port, frames, labels))
            b = asyncio.create_task(_client(port, frames, labels))
            await asyncio.sleep(1.0)
            nonlocal stalled
            stalled = _stalled_client(port)
            return await a, await b, labels, stalled.getsockname()[1]

        got_a, got_b, labels, stalled_port = asyncio.run(main())
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        if stalled is not None:
            stalled.close()
    t_end_us = time.monotonic_ns() / 1e3
    assert proc.returncode == 0, err
    want = list(load_markerset("plug-in-gait-39").labels)
    assert labels == [want, want]
    truth_scene = Scene.default(seed=0)
    assert truth_scene.labels[:39] == want
    offline = _reprocess(take, cal)
    assert sorted(offline) == list(range(frames))
    for got in (got_a, got_b):
        assert [k for k, _, _ in got] == list(range(frames))  # every frameset, in order, none lost
        t = np.array([ts for _, ts, _ in got], float)
        assert t_start_us < t[0] < t[-1] < t_end_us  # the host's monotonic clock, µs
        np.testing.assert_allclose(np.diff(t), 1e6 / RATE, atol=500)  # strobe to strobe
        xyz = np.stack([x for _, _, x in got])  # (F, 39, 3) mm
        # what was streamed is the take's reconstruction, in mm (float32 on the wire)
        np.testing.assert_allclose(xyz, np.stack([offline[k] for k in range(frames)]), rtol=1e-6, atol=1e-3)
        seen = np.isfinite(xyz).all(axis=2)
        # How many markers are labelled, and how often a label lands on the wrong marker, is
        # reconstruction's to show (tests/host_sdk/recon and the demo, 8 cameras at 120 Hz); 4
        # cameras at 30 Hz label less well. The stream carries exactly what reconstruction made
        # (above); against the truth, its labelled markers sit in mm, in the world's axes, in
        # the labels' order, where the truth has them.
        assert seen.sum() >= 100
        true_mm = 1e3 * truth_scene.markers_at(np.arange(frames) / RATE + EXPOSURE_S / 2)[:, :39]
        err_mm = np.linalg.norm(xyz - true_mm, axis=2)[seen]
        assert np.median(err_mm) < 1.0, (np.median(err_mm), np.mean(err_mm > 5.0))
    summary = json.loads(out)
    assert summary["published"] == frames and summary["strobes"] == frames
    clients = {c["client"]: c for c in summary["clients"]}
    slow = clients[f"127.0.0.1:{stalled_port}"]
    assert slow["dropped"] > 0 and slow["sent"] + slow["dropped"] == frames  # every frame sent or counted lost
    assert sorted(c["dropped"] for c in clients.values()) == [0, 0, slow["dropped"]]


def test_sigterm_ends_live_cleanly_with_the_board_stopped():
    proc, port = _start("--rig", "sim", "--cameras", "2", "--rate", "20", "--json")
    try:
        s = socket.create_connection(("127.0.0.1", port))
        cmd = b"StreamFrames AllFrames 3D\0"
        s.sendall(struct.pack("<II", 8 + len(cmd), 1) + cmd)
        buf = b""
        kinds = []
        deadline = time.monotonic() + 60
        while kinds.count(3) < 20 and time.monotonic() < deadline:  # 20 data packets: it is capturing
            buf += s.recv(65536)
            while len(buf) >= 8 and len(buf) >= struct.unpack_from("<I", buf)[0]:
                size, kind = struct.unpack_from("<II", buf)
                kinds.append(kind)
                buf = buf[size:]
        udp, listening = _sockets(proc.pid)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
        while True:  # what was still queued, then NoMoreData, then the hang-up
            chunk = s.recv(65536)
            if not chunk:
                break
            buf += chunk
        while len(buf) >= 8:
            size, kind = struct.unpack_from("<II", buf)
            kinds.append(kind)
            buf = buf[size:]
        s.close()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    summary = json.loads(out)
    assert summary["interrupted"] is True
    assert summary["strobes"] == summary["framesets"] == summary["published"]  # every strobe placed and sent
    assert kinds[0] == 1 and kinds[-1] == 4  # "QTM RT Interface connected" first, NoMoreData last
    assert udp == []  # no UDP socket at all: nothing broadcast, multicast or discovered
    assert listening == [f"0100007F:{port:04X}"]  # one TCP listener, on 127.0.0.1 only
    assert kinds.count(3) == summary["published"]


def _sockets(pid: int) -> tuple[list[str], list[str]]:
    """The process's UDP sockets (local addresses) and listening TCP sockets, from /proc."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])

    def table(name: str, state: str | None) -> list[str]:
        try:
            rows = open(f"/proc/net/{name}").read().splitlines()[1:]
        except OSError:
            return []
        return [r.split()[1] for r in rows if r.split()[9] in inodes and (state is None or r.split()[3] == state)]

    return table("udp", None) + table("udp6", None), table("tcp", "0A") + table("tcp6", "0A")


@pytest.mark.parametrize("serve, message", [("127.0.0.1:notaport", "is not a number"),
                                            ("192.0.2.1:22223", "no interface of this host has that address")])
def test_bad_serve_address_is_one_line(serve, message):
    r = subprocess.run([*CLI, "live", "--rig", "sim", "--serve", serve], capture_output=True, text=True, timeout=60)
    assert r.returncode == 1
    assert message in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_port_in_use_is_one_line():
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        r = subprocess.run([*CLI, "live", "--rig", "sim", "--serve", f"127.0.0.1:{port}"], capture_output=True,
                           text=True, timeout=60)
    assert r.returncode == 1
    assert "the port is in use" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_a_rig_without_camera_models_needs_calibration():
    from host_sdk.cli.live import _cameras
    from host_sdk.errors import UsageError

    class Rig:
        backend = None
        camera_names = ["cam0"]

    with pytest.raises(UsageError, match="--calibration is needed"):
        _cameras(Rig(), None)
