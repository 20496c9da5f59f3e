"""oak_device.OakDevice: one device and pipeline per MXID, reopened after a stop.

The device-only part is a small stand-in that does what depthai v3 does where it matters
(depthai-core src/device/DeviceBase.cpp, src/pipeline/Pipeline.cpp): getAllAvailableDevices
lists only devices nothing holds open (booted ones are skipped); Pipeline.stop() closes its
output queues and the device; building on a closed device raises RuntimeError. DeviceInfo,
MessageQueue, ImgFrame and CameraFeatures are depthai's own.
"""

import datetime
import threading

import depthai as dai
import numpy as np
import pytest

from host_sdk.cameras import CameraError, open_camera
from host_sdk.cameras.oak import OakSettings
from host_sdk.cameras.oak_device import OakDevice, OakSocket, sensor_resolution

MXID = "18443010D1B2F40F00"


class Host:
    """The USB bus as depthai sees it: which devices exist and which are open."""

    def __init__(self, *ids):
        self.ids = list(ids)
        self.devices = []
        self.pipelines = []

    def available(self):
        busy = {d.info.getDeviceId() for d in self.devices if not d.closed}
        return [dai.DeviceInfo(i) for i in self.ids if i not in busy]  # booted devices are skipped

    def open_device(self, info):
        if info.getDeviceId() not in {i.getDeviceId() for i in self.available()}:
            raise RuntimeError("Failed to connect to device, error message: X_LINK_DEVICE_ALREADY_IN_USE")
        d = Device(info)
        self.devices.append(d)
        return d

    def build(self, device, sockets):
        if device.closed:
            raise RuntimeError("Device already closed or disconnected")  # std::system_error -> RuntimeError
        p = Pipeline(device, [s.socket for s in sockets])
        self.pipelines.append(p)
        return p, {s: (p.queues[s], dai.MessageQueue("control", 4, False)) for s in p.sockets}


class Device:
    def __init__(self, info):
        self.info, self.closed = info, False

    def isClosed(self):
        return self.closed

    def close(self):
        self.closed = True


class Pipeline:
    def __init__(self, device, sockets):
        self.device, self.sockets, self.running = device, sockets, False
        self.queues = {s: dai.MessageQueue(s, 8, False) for s in sockets}

    def start(self):
        if self.device.closed:
            raise RuntimeError("Device already closed or disconnected")
        self.running = True

    def stop(self):  # PipelineImpl::stop: output queues closed, then the default device
        for q in self.queues.values():
            q.close()
        self.device.close()
        self.running = False

    def send(self, socket, seq):
        f = dai.ImgFrame()
        f.setType(dai.ImgFrame.Type.GRAY8)
        f.setWidth(4)
        f.setHeight(4)
        f.setData(np.full(16, seq, np.uint8))
        f.setSequenceNum(seq)
        f.setTimestamp(datetime.timedelta(seconds=50, microseconds=seq))
        f.setTimestampDevice(datetime.timedelta(seconds=9, microseconds=seq))
        self.queues[socket].send(f)


@pytest.fixture
def host():
    h = Host(MXID, "14442C10D13EABCE00")
    yield h
    OakDevice._open.clear()


def camera(host, socket):
    url = f"oak://{MXID}?socket={socket}&size=4x4"
    dev = OakDevice.acquire(url, MXID, find=host.available, open_device=host.open_device, build=host.build)
    return open_camera(url, connect=OakSocket(dev))


def test_stop_then_start_reopens_the_closed_device(host):
    cam = camera(host, "CAM_B")
    cam.start()
    host.pipelines[-1].send("CAM_B", 1)
    assert cam.read(1.0).seq == 1
    cam.stop()
    assert host.devices[0].closed  # depthai's Pipeline.stop() closed it
    cam.start()  # a pipeline on the closed device would raise RuntimeError
    assert len(host.devices) == 2 and not host.devices[1].closed
    assert host.devices[1].info.getDeviceId() == MXID
    host.pipelines[-1].send("CAM_B", 2)
    assert cam.read(1.0).seq == 2
    cam.close()
    assert host.devices[1].closed and OakDevice._open == {}


def test_two_sockets_of_one_device_share_it_and_its_pipeline(host):
    b = camera(host, "CAM_B")
    c = camera(host, "CAM_C")  # the device is open, so depthai no longer lists it
    assert [i.getDeviceId() for i in host.available()] == ["14442C10D13EABCE00"]
    b.start()
    c.start()  # restarts the pipeline with both sockets
    p = host.pipelines[-1]
    assert p.sockets == ["CAM_B", "CAM_C"] and p.running
    p.send("CAM_B", 7)
    p.send("CAM_C", 8)
    assert (b.read(1.0).seq, c.read(1.0).seq) == (7, 8)
    b.stop()  # CAM_C goes on in a pipeline of its own socket
    p = host.pipelines[-1]
    assert p.sockets == ["CAM_C"] and p.running
    p.send("CAM_C", 9)
    assert c.read(1.0).seq == 9
    b.close()
    assert not host.devices[-1].closed  # CAM_C still uses the device
    c.close()
    assert all(d.closed for d in host.devices) and OakDevice._open == {}


def test_a_reader_on_a_socket_whose_queue_a_restart_replaced_reads_on(host):
    b = camera(host, "CAM_B")
    c = camera(host, "CAM_C")
    b.start()
    got = []
    reader = threading.Thread(target=lambda: got.append(b.read(5.0)))
    reader.start()
    threading.Event().wait(0.05)
    c.start()  # CAM_B's old queue closes under the waiting read
    reader.join(5)
    assert got == [None]  # not CameraDisconnected: the camera is still there
    host.pipelines[-1].send("CAM_B", 3)
    assert b.read(1.0).seq == 3
    b.close()
    c.close()


def test_a_device_that_is_not_there_or_a_socket_opened_twice(host):
    with pytest.raises(CameraError, match="no OAK device NOSUCH on this host"):
        OakDevice.acquire("oak://NOSUCH", "NOSUCH", find=host.available, open_device=host.open_device,
                          build=host.build)
    b = camera(host, "CAM_B")
    b2 = camera(host, "CAM_B")
    b.start()
    with pytest.raises(CameraError, match="already streaming"):
        b2.start()
    b.close()
    b2.close()


def features(socket, w, h):
    f = dai.CameraFeatures()
    f.socket, f.width, f.height = socket, w, h
    return f


def test_a_triggered_socket_is_built_at_the_sensor_s_full_resolution():
    # depthai-core issue 897: no frames with an external trigger in the OV9282's 400P mode.
    feats = [features(dai.CameraBoardSocket.CAM_B, 1280, 800), features(dai.CameraBoardSocket.CAM_A, 1920, 1200)]
    s = OakSettings(socket="CAM_B", size=(640, 400), trigger="snapshot")
    assert sensor_resolution(feats, s) == (1280, 800)
    s.trigger = "off"
    assert sensor_resolution(feats, s) is None  # free-running: depthai picks the mode
    s = OakSettings(socket="CAM_B", size=(1280, 800), trigger="fsync", fps=60)
    assert sensor_resolution(feats, s) is None  # already the full resolution
    assert sensor_resolution(feats, OakSettings(socket="CAM_D", size=(640, 400))) is None  # not listed
