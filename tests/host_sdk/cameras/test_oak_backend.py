"""oak:// against depthai's real types: ImgFrame, CameraControl and MessageQueue, no device.

The device-only part (boot, pipeline build) is replaced by a `connect` that hands the backend a
real dai.MessageQueue, fed as the device's XLink reader feeds it: with real ImgFrames.
"""

import datetime
import sys
import threading
import time

import cv2
import depthai as dai  # a [test] dependency: a broken install must fail here, not skip the file
import numpy as np
import pytest

from host_sdk.cameras import CameraDisconnected, CameraError, open_camera  # noqa: E402
from host_sdk.cameras.oak import find_oak_devices, parse_oak_url  # noqa: E402
from host_sdk.cameras.oak_camera import OakStream  # noqa: E402
from host_sdk.cameras.oak_convert import apply_controls, device_us, image_of, iso_of, read_frame  # noqa: E402

T = dai.ImgFrame.Type


def img_frame(kind, w, h, data, *, seq=0, ts=datetime.timedelta(0), exposure_us=0, stride=None, host_ts=None):
    f = dai.ImgFrame()
    f.setType(kind)
    f.setWidth(w)
    f.setHeight(h)
    if stride is not None:
        f.setStride(stride)
    f.setData(np.ascontiguousarray(data, dtype=np.uint8).ravel())
    f.setSequenceNum(seq)
    f.setTimestampDevice(ts)
    if host_ts is not None:
        f.setTimestamp(host_ts)
    cam = f.cam
    cam.exposureTimeUs = exposure_us
    f.cam = cam
    return f


def test_gray8_and_raw8_match_depthais_own_frame():
    img = np.random.default_rng(1).integers(0, 256, (12, 20), dtype=np.uint8)
    for kind in (T.GRAY8, T.RAW8):
        f = img_frame(kind, 20, 12, img)
        out = image_of(f)
        assert out.shape == (12, 20) and out.dtype == np.uint8
        assert np.array_equal(out, img) and np.array_equal(out, f.getFrame())


def test_nv12_gives_the_luma_plane_as_opencv_reads_it():
    rng = np.random.default_rng(2)
    y = rng.integers(0, 256, (12, 16), dtype=np.uint8)
    uv = rng.integers(0, 256, (6, 16), dtype=np.uint8)
    f = img_frame(T.NV12, 16, 12, np.vstack([y, uv]))
    out = image_of(f)
    assert np.array_equal(out, y)
    assert np.array_equal(out, cv2.cvtColor(f.getFrame(), cv2.COLOR_YUV2GRAY_NV12))


def test_padded_rows_are_cropped_to_the_width():
    img = np.random.default_rng(3).integers(0, 256, (5, 6), dtype=np.uint8)
    padded = np.zeros((5, 8), np.uint8)
    padded[:, :6] = img
    f = img_frame(T.GRAY8, 6, 5, padded, stride=8)
    out = image_of(f)
    assert np.array_equal(out, img) and out.flags.owndata  # a copy: outlives the message


def test_formats_without_8bit_luma_and_short_buffers_are_clear_errors():
    with pytest.raises(CameraError, match="RGB888i is not 8-bit luma; request GRAY8"):
        image_of(img_frame(T.RGB888i, 4, 4, np.zeros(48)))
    with pytest.raises(CameraError, match="corrupt"):
        image_of(img_frame(T.GRAY8, 8, 8, np.zeros(10)))


def test_device_timestamp_is_exposure_start_in_integer_us():
    ts = datetime.timedelta(days=40, seconds=5, microseconds=123_457)  # long uptime: no float loss
    f = img_frame(T.GRAY8, 2, 2, np.zeros(4), ts=ts, exposure_us=800)
    assert device_us(f) == (40 * 86400 + 5) * 1_000_000 + 123_457 - 800
    assert f.getTimestampDevice() // datetime.timedelta(microseconds=1) - device_us(f) == 800  # depthai stamps the end


def test_controls_for_each_trigger_mode_on_a_real_cameracontrol():
    c = apply_controls(dai.CameraControl(), exposure_us=500, iso=iso_of(2.0), trigger="snapshot")
    assert c.getExposureTime() == datetime.timedelta(microseconds=500) and c.getSensitivity() == 200
    assert c.getCommand(dai.CameraControl.Command.EXTERNAL_TRIGGER) and c.lowPowerNumFramesBurst == 1
    assert c.lowPowerNumFramesDiscard == 0
    c = apply_controls(dai.CameraControl(), exposure_us=None, iso=None, trigger="fsync")
    assert c.frameSyncMode == dai.CameraControl.FrameSyncMode.INPUT
    assert not c.getCommand(dai.CameraControl.Command.AE_MANUAL)
    c = apply_controls(dai.CameraControl(), exposure_us=None, iso=None, trigger="off")
    assert c.frameSyncMode == dai.CameraControl.FrameSyncMode.OFF
    with pytest.raises(CameraError, match="gain 20"):
        iso_of(20)


def test_queue_empty_timeout_and_closed():
    q = dai.MessageQueue("cam", 4, False)
    assert read_frame(q, 0.0, "c", "oak://X") is None
    assert read_frame(q, 0.02, "c", "oak://X") is None
    q.send(img_frame(T.GRAY8, 2, 2, np.full(4, 9), seq=41))
    f = read_frame(q, 1.0, "c", "oak://X")
    assert (f.camera, f.seq, int(f.image[0, 0])) == ("c", 41, 9)
    threading.Timer(0.05, q.close).start()  # the device goes away while read waits
    with pytest.raises(CameraDisconnected) as exc:
        read_frame(q, 30.0, "c", "oak://X")
    assert "queue closed" in str(exc.value) and "\n" not in str(exc.value)


class Feeder:
    """connect(settings) -> OakStream over real depthai queues, sending ImgFrames like a device: each
    stamped on the device clock and, by depthai's time sync, on the host's (exposure end)."""

    def __init__(self, n=None, vanish_after=None):
        self.n, self.vanish_after = n, vanish_after
        self.settings = None
        self.host_end_ns = {}
        self.stopped = threading.Event()

    def __call__(self, settings):
        self.settings = settings
        self.queue = dai.MessageQueue("frames", settings.queue_size, False)
        self.control = dai.MessageQueue("control", 8, False)
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()
        return OakStream(self.queue, self.control, self.stop)

    def stop(self):  # as pipeline.stop() does: the output queues close
        self.stopped.set()
        self.queue.close()

    def _run(self):
        w, h = self.settings.size
        k = 0
        while not self.stopped.is_set() and (self.n is None or k < self.n):
            if self.vanish_after is not None and k == self.vanish_after:
                self.queue.close()
                return
            ts = datetime.timedelta(seconds=100) + k * datetime.timedelta(microseconds=5000)
            host = datetime.timedelta(microseconds=time.monotonic_ns() // 1000 - 3000)  # exposed 3 ms ago
            self.host_end_ns[k] = host // datetime.timedelta(microseconds=1) * 1000
            self.queue.send(img_frame(T.GRAY8, w, h, np.full(w * h, k % 256), seq=k, ts=ts, exposure_us=500,
                                      host_ts=host))
            k += 1
            time.sleep(0.002)


def test_oak_camera_end_to_end_through_real_queues():
    feeder = Feeder(n=30)
    cam = open_camera("oak://TESTMXID?size=32x24&queue=64", connect=feeder)
    assert (cam.info.width, cam.info.height, cam.info.hardware_sync) == (32, 24, True)
    cam.configure(exposure_us=500, gain=2.0, external_trigger=True)
    t0 = time.monotonic_ns()
    cam.start()
    assert (feeder.settings.exposure_us, feeder.settings.gain, feeder.settings.trigger) == (500, 2.0, "snapshot")
    feeder.thread.join(timeout=10)
    time.sleep(0.02)
    frames = []
    while (f := cam.read(0.2)) is not None:
        frames.append(f)
    t_read = time.monotonic_ns()
    assert [f.seq for f in frames] == list(range(30))
    assert [f.t_device_us for f in frames] == [100_000_000 + 5000 * k - 500 for k in range(30)]
    assert all(f.image.shape == (24, 32) and int(f.image[3, 5]) == f.seq for f in frames)
    # Host time is depthai's host-clock stamp of the exposure start, not when Python got the frame.
    assert [f.t_host_ns for f in frames] == [feeder.host_end_ns[k] - 500_000 for k in range(30)]
    assert all(t0 - 4_000_000 <= f.t_host_ns < t_read for f in frames)
    cam.configure(exposure_us=700, gain=3.0)  # while running: sent as a CameraControl
    ctrl = feeder.control.get(datetime.timedelta(seconds=1))
    assert ctrl.getExposureTime() == datetime.timedelta(microseconds=700) and ctrl.getSensitivity() == 300
    with pytest.raises(CameraError, match="fixed while running"):
        cam.configure(external_trigger=False)
    cam.close()
    with pytest.raises(CameraDisconnected):
        cam.read(0.0)


def test_stop_keeps_frames_already_delivered():
    feeder = Feeder(n=5)
    cam = open_camera("oak://TESTMXID?size=4x4&queue=16", connect=feeder)
    cam.start()
    feeder.thread.join(timeout=10)
    cam.stop()
    assert feeder.stopped.is_set()
    assert [cam.read(0.0).seq for _ in range(5)] == list(range(5))
    assert cam.read(0.0) is None
    cam.configure(external_trigger=False)  # stopped: the trigger mode may change
    assert cam.info.hardware_sync is False
    cam.close()


def test_stop_from_another_thread_ends_a_waiting_read_quietly():
    feeder = Feeder(n=0)
    cam = open_camera("oak://TESTMXID?size=4x4", connect=feeder)
    cam.start()
    result = []
    reader = threading.Thread(target=lambda: result.append(cam.read(30.0)))
    reader.start()
    time.sleep(0.05)
    cam.stop()
    reader.join(timeout=10)
    assert not reader.is_alive() and result == [None]  # a stop, not CameraDisconnected
    cam.close()


def test_device_vanishing_mid_stream_raises_one_line_without_hanging():
    feeder = Feeder(vanish_after=10)
    cam = open_camera("oak://TESTMXID?size=4x4&queue=32", connect=feeder)
    cam.start()
    got = []
    with pytest.raises(CameraDisconnected) as exc:
        while True:
            f = cam.read(30.0)  # a hang would show as a 30 s wait and then None, failing below
            assert f is not None
            got.append(f.seq)
    assert got == list(range(10))
    assert str(exc.value).startswith("oak://TESTMXID?size=4x4&queue=32: ") and "\n" not in str(exc.value)
    cam.close()


@pytest.mark.parametrize("url, needle", [
    ("oak://", "names no device"),
    ("oak://X?trigger=sometimes", "trigger='sometimes'"),
    ("oak://X?trigger=fsync", "give fps="),
    ("oak://X?size=big", "malformed"),
    ("oak://X?iso=100", "unknown option 'iso'"),
])
def test_bad_oak_urls(url, needle):
    with pytest.raises(CameraError, match=needle.replace("?", r"\?")):
        parse_oak_url(url)


def test_url_options():
    dev, s = parse_oak_url("oak://18443010D1B2F40F00?socket=CAM_B&size=640x400&trigger=fsync&fps=120&queue=4")
    assert (dev, s.socket, s.size, s.trigger, s.fps, s.queue_size) == ("18443010D1B2F40F00", "CAM_B", (640, 400),
                                                                       "fsync", 120.0, 4)


def test_unknown_device_id_is_a_clear_error():
    with pytest.raises(CameraError) as exc:
        open_camera("oak://NOSUCHDEVICE000")
    msg = str(exc.value)
    assert "no OAK device NOSUCHDEVICE000 on this host" in msg and "mocap-rig devices" in msg and "\n" not in msg
    assert isinstance(find_oak_devices(), list)


def test_without_depthai_opening_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "depthai", None)  # import depthai now raises ImportError
    with pytest.raises(CameraError) as exc:
        open_camera("oak://14442C10D13EABCE00")
    assert str(exc.value) == "oak:// cameras need depthai: pip install 'mocap-rig[oak]'"
    assert find_oak_devices() == []
