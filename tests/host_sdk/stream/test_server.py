"""The QTM RT server against Qualisys' own Python client (qtm-rt), fed frames of known positions."""

from __future__ import annotations

import asyncio
import socket
import struct
import threading
import time
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import qtm_rt
from qtm_rt.packet import QRTComponentType
from qtm_rt.protocol import QRTCommandException

from host_sdk.stream import RigParameters, RTServer, StreamError, StreamFrame, parse_address

LABELS = ["LFHD", "RFHD", "LBHD", "RBHD"]
RATE = 200.0


def truth(k: int) -> np.ndarray:
    """(M, 3) m: marker m of frame k, distinct in every coordinate; marker 2 unseen on odd frames."""
    xyz = np.array([[0.1 * m + 1e-3 * k, -0.2 * m + 2e-3 * k, 1.0 + 0.05 * m] for m in range(len(LABELS))])
    if k % 2:
        xyz[2] = np.nan
    return xyz


def frame(k: int) -> StreamFrame:
    return StreamFrame(k, 1_000_000 + 5000 * k, truth(k), residual=np.full(len(LABELS), 0.0005),
                       free_xyz=np.array([[0.5, 0.5, 0.01 * k]]), free_id=np.array([7 + k]),
                       free_residual=np.array([0.001]))


class Feeder:
    """Publishes frames 0..n-1 at RATE once started."""

    def __init__(self, server: RTServer, n: int, rate: float = RATE):
        self.server, self.n, self.rate = server, n, rate
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        t0 = time.monotonic()
        for k in range(self.n):
            delay = t0 + k / self.rate - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            self.server.publish(frame(k))
        self.server.end()


@pytest.fixture
def server():
    s = RTServer(RigParameters(LABELS, rate_hz=RATE, cameras=["cam0", "cam1"]), "127.0.0.1", 0).start()
    yield s
    s.close()


async def _collect(port: int, components: list[str], until: int, frames="allframes") -> list:
    conn = await qtm_rt.connect("127.0.0.1", port=port, version="1.25")
    assert conn is not None
    got, done = [], asyncio.get_running_loop().create_future()

    def on_packet(p):
        got.append(p)
        if p.framenumber >= until - 1 and not done.done():
            done.set_result(None)

    await conn.stream_frames(frames=frames, components=components, on_packet=on_packet)
    await asyncio.wait_for(done, 20)
    await conn.stream_frames_stop()
    conn.disconnect()
    return got


def test_parameters_list_the_labels_and_the_rate(server):
    async def main():
        conn = await qtm_rt.connect("127.0.0.1", port=server.address[1], version="1.25")
        assert conn is not None
        d3 = ET.fromstring(await conn.get_parameters(["3d"]))
        every = ET.fromstring(await conn.get_parameters(["all"]))
        version = await conn.qtm_version()
        order = await conn.byte_order()
        conn.disconnect()
        return d3, every, version, order

    d3, every, version, order = asyncio.run(main())
    assert d3.tag == "QTM_Parameters_Ver_1.25"
    assert [e.text for e in d3.findall("./The_3D/Label/Name")] == LABELS
    assert d3.find("./The_3D/Labels").text == str(len(LABELS))
    assert d3.find("General") is None  # only what was asked for
    assert float(every.find("./General/Frequency").text) == RATE
    assert [e.text for e in every.findall("./General/Camera/Serial")] == ["cam0", "cam1"]
    assert version.startswith(b"QTM Version is") and order == b"Byte order is little endian"


def test_stream_3d_every_frame_in_order_in_mm(server):
    n = 120
    feeder = Feeder(server, n)

    async def main():
        task = asyncio.create_task(_collect(server.address[1], ["3d"], n))
        await asyncio.sleep(0.3)  # connected and streaming before the first frame
        feeder.thread.start()
        return await task

    got = asyncio.run(main())
    assert [p.framenumber for p in got] == list(range(n))
    for p in got:
        info, markers = p.get_3d_markers()
        assert info.marker_count == len(LABELS)
        xyz = np.array([[m.x, m.y, m.z] for m in markers])
        np.testing.assert_allclose(xyz, 1e3 * truth(p.framenumber), rtol=1e-6, atol=1e-3)  # float32 mm
        assert p.timestamp == 1_000_000 + 5000 * p.framenumber
    assert np.isnan([m.x for m in got[1].get_3d_markers()[1]][2])  # unseen: NaN, as QTM sends it


def test_residuals_and_unlabelled_markers(server):
    n = 20
    feeder = Feeder(server, n)

    async def main():
        task = asyncio.create_task(_collect(server.address[1], ["3dres", "3dnolabels"], n))
        await asyncio.sleep(0.3)
        feeder.thread.start()
        return await task

    got = asyncio.run(main())
    p = got[4]
    assert set(p.components) == {QRTComponentType.Component3dRes, QRTComponentType.Component3dNoLabels}
    _, res = p.get_3d_markers_residual()
    assert [round(m.residual, 3) for m in res] == [0.5] * len(LABELS)
    _, free = p.get_3d_markers_no_label()
    assert [(round(m.z, 3), m.id) for m in free] == [(10.0 * p.framenumber, 7 + p.framenumber)]


def test_frequency_divisor_sends_every_nth_frame(server):
    n = 40
    feeder = Feeder(server, n)

    async def main():
        task = asyncio.create_task(_collect(server.address[1], ["3d"], n - 3, frames="frequencydivisor:4"))
        await asyncio.sleep(0.3)
        feeder.thread.start()
        return await task

    got = asyncio.run(main())
    assert [p.framenumber for p in got] == list(range(0, n, 4))


def test_unsupported_commands_get_an_error_packet(server):
    async def main():
        conn = await qtm_rt.connect("127.0.0.1", port=server.address[1], version="1.25")
        errors = []
        for call in (lambda: conn.stream_frames(components=["2d"], on_packet=lambda p: None),
                     lambda: conn.get_parameters(["6d"]),
                     lambda: conn.new()):
            try:
                await call()
            except QRTCommandException as exc:
                errors.append(str(exc))
        conn.disconnect()
        return errors

    errors = asyncio.run(main())
    assert len(errors) == 3
    assert "component 2d not supported" in errors[0]
    assert "6d" in errors[1] and "Command not supported: new" in errors[2]


def test_a_version_other_than_1_25_is_refused(server):
    async def main():
        return await qtm_rt.connect("127.0.0.1", port=server.address[1], version="1.26")

    assert asyncio.run(main()) is None  # qtm-rt gives up on an Error answer to Version


def _raw_client(port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # a small window: it fills at once
    s.connect(("127.0.0.1", port))
    cmd = b"StreamFrames AllFrames 3D\0"
    s.sendall(struct.pack("<II", 8 + len(cmd), 1) + cmd)
    return s


def test_a_client_that_stops_reading_loses_frames_and_stalls_nobody():
    n = 2000
    # 256 frames queued: 0.6 s of slack for the reading client on a loaded machine, far less than
    # the 5 s the stalled one leaves unread
    server = RTServer(RigParameters(LABELS, rate_hz=RATE), "127.0.0.1", 0, queue_frames=256).start()
    try:
        stalled = _raw_client(server.address[1])
        feeder = Feeder(server, n, rate=400.0)  # 5 s of frames, more than the queue and socket buffers hold

        async def main():
            task = asyncio.create_task(_collect(server.address[1], ["3d"], n))
            await asyncio.sleep(0.3)
            feeder.thread.start()
            return await task

        got = asyncio.run(main())
        feeder.thread.join()
        stalled_port = stalled.getsockname()[1]
    finally:
        server.close(flush_s=0.5)
        stalled.close()
    stats = {c["client"]: c for c in server.stats()["clients"]}
    mine = stats[f"127.0.0.1:{stalled_port}"]
    assert [p.framenumber for p in got] == list(range(n))  # the reading client lost nothing
    assert mine["dropped"] > 0
    assert mine["sent"] + mine["dropped"] == n  # sent (into its socket) or counted lost, nothing unaccounted
    others = [c for k, c in stats.items() if c is not mine]
    assert all(c["dropped"] == 0 for c in others)


def test_address_errors():
    assert parse_address("127.0.0.1:9000") == ("127.0.0.1", 9000)
    assert parse_address(":9000") == ("127.0.0.1", 9000)
    with pytest.raises(StreamError, match="not a number"):
        parse_address("127.0.0.1:port")
    with pytest.raises(StreamError, match="outside"):
        parse_address("127.0.0.1:70000")
    with RTServer(RigParameters(LABELS, RATE), "127.0.0.1", 0) as taken:
        with pytest.raises(StreamError, match="in use"):
            RTServer(RigParameters(LABELS, RATE), "127.0.0.1", taken.address[1]).start()
    with pytest.raises(StreamError, match="no interface"):
        RTServer(RigParameters(LABELS, RATE), "192.0.2.1", 0).start()
