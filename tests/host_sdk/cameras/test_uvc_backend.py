"""uvc:// through a real cv2.VideoCapture, on files OpenCV reads with the same API as a camera."""

import logging
import time

import cv2
import numpy as np
import pytest

from host_sdk.cameras import CameraDisconnected, CameraError, open_camera
from host_sdk.cameras.uvc import exposure_value, parse_uvc_url, to_gray8


def bt601(bgr):
    """ITU-R BT.601 luma, the weights OpenCV documents for BGR2GRAY."""
    b, g, r = (bgr[..., i].astype(np.float64) for i in range(3))
    return 0.299 * r + 0.587 * g + 0.114 * b


def drain(cam, timeout=1.0):
    """Every frame until the camera reports it is gone."""
    frames = []
    with pytest.raises(CameraDisconnected) as exc:
        while True:
            f = cam.read(timeout)
            assert f is not None, "read timed out: end of stream must raise CameraDisconnected, not go quiet"
            frames.append(f)
    return frames, str(exc.value)


@pytest.fixture
def png_sequence(tmp_path):
    rng = np.random.default_rng(4)
    images = [rng.integers(0, 256, (24, 32, 3), dtype=np.uint8) for _ in range(6)]
    for i, im in enumerate(images):
        assert cv2.imwrite(str(tmp_path / f"f_{i:03d}.png"), im)
    return f"uvc://file{tmp_path}/f_%03d.png", images


def write_avi(path, n, fps, size=(64, 48)):
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, size)
    assert w.isOpened()
    for i in range(n):
        w.write(np.full((size[1], size[0], 3), (i * 7) % 200 + 20, np.uint8))
    w.release()
    return [(i * 7) % 200 + 20 for i in range(n)]


def test_to_gray8_is_bt601_luma_for_every_layout():
    rng = np.random.default_rng(0)
    bgr = rng.integers(0, 256, (9, 11, 3), dtype=np.uint8)
    # OpenCV rounds 14-bit fixed-point weights: within one DN of the exact luma.
    assert np.abs(to_gray8(bgr).astype(float) - bt601(bgr)).max() < 1
    bgra = np.dstack([bgr, rng.integers(0, 256, (9, 11), dtype=np.uint8)])
    assert np.array_equal(to_gray8(bgra), to_gray8(bgr))  # alpha plays no part
    assert np.array_equal(to_gray8(bgr[:, :, :1]), bgr[:, :, 0])
    wide = rng.integers(0, 65536, (4, 5), dtype=np.uint16)
    assert np.array_equal(to_gray8(wide), (wide >> 8).astype(np.uint8))
    for bad in (np.zeros((3, 4), np.float32), np.zeros((3, 4, 2), np.uint8), np.zeros(5, np.uint8)):
        with pytest.raises(CameraError):
            to_gray8(bad)


def test_image_sequence_frames_counters_and_end_of_stream(png_sequence):
    url, images = png_sequence
    cam = open_camera(url)
    assert (cam.info.width, cam.info.height) == (32, 24) and cam.info.hardware_sync is False
    t0 = time.monotonic_ns()
    cam.start()
    frames, why = drain(cam)
    t1 = time.monotonic_ns()
    assert [f.seq for f in frames] == list(range(len(images)))
    for f, im in zip(frames, images):
        assert f.camera == cam.info.name and f.image.dtype == np.uint8 and f.image.shape == (24, 32)
        assert np.abs(f.image.astype(float) - bt601(im)).max() < 1  # PNG is lossless: luma to one DN
    hosts = [f.t_host_ns for f in frames]
    assert t0 <= hosts[0] and hosts == sorted(hosts) and hosts[-1] <= t1
    # An image sequence has no clock of its own: the device stamp is the host's, in µs.
    assert [f.t_device_us for f in frames] == [h // 1000 for h in hosts]
    assert "\n" not in why and "end of stream" in why
    cam.close()
    cam.close()  # idempotent
    with pytest.raises(CameraDisconnected):
        cam.read(0.0)


def test_video_file_timestamps_are_the_stream_clock(tmp_path):
    levels = write_avi(tmp_path / "take.avi", n=20, fps=25.0)
    cam = open_camera(f"uvc://file{tmp_path}/take.avi", buffer=32)
    cam.start()
    frames, _ = drain(cam)
    assert [f.seq for f in frames] == list(range(20))
    assert [f.t_device_us for f in frames] == [k * 40_000 for k in range(20)]  # 25 fps: 40 ms apart
    means = np.array([f.image.mean() for f in frames])
    assert np.abs(means - np.array(levels)).max() < 3  # MJPG is lossy, but a flat field keeps its level
    cam.close()


def test_bounded_buffer_keeps_the_newest_frames(tmp_path):
    write_avi(tmp_path / "fast.avi", n=20, fps=30.0)
    cam = open_camera(f"uvc://file{tmp_path}/fast.avi", buffer=4)
    cam.start()
    cam._thread.join(timeout=10)  # the grab thread reads the whole file before we read anything
    frames, _ = drain(cam)
    assert [f.seq for f in frames] == [16, 17, 18, 19]
    assert cam.overflowed == 16
    cam.close()


def test_stop_keeps_delivered_frames_and_start_resumes(tmp_path):
    write_avi(tmp_path / "long.avi", n=400, fps=30.0, size=(320, 240))
    cam = open_camera(f"uvc://file{tmp_path}/long.avi", buffer=2)
    cam.start()
    first = cam.read(2.0)
    cam.stop()
    assert cam._thread is None
    pos = cam._cap.get(cv2.CAP_PROP_POS_FRAMES)
    kept = []
    while (f := cam.read(0.05)) is not None:
        kept.append(f)
    assert len(kept) <= 2 and cam._cap.get(cv2.CAP_PROP_POS_FRAMES) == pos  # nothing grabbed after stop
    cam.start()
    later = cam.read(2.0)
    seqs = [first.seq] + [f.seq for f in kept] + [later.seq]
    assert seqs == sorted(set(seqs)) and later.seq == int(pos)  # resumes at the next frame
    cam.close()


def test_configure_on_a_source_without_controls_warns_not_fails(png_sequence, caplog):
    cam = open_camera(png_sequence[0])
    with caplog.at_level(logging.WARNING, logger="host_sdk.cameras.uvc"):
        cam.configure(exposure_us=500, gain=2.0)
    assert any("did not take manual exposure 500" in r.getMessage() for r in caplog.records)
    assert any("did not take gain 2.0" in r.getMessage() for r in caplog.records)
    with pytest.raises(CameraError, match="outside 1..1e6"):
        cam.configure(exposure_us=0)
    cam.close()


@pytest.mark.parametrize("url, needle", [
    ("uvc://57", "cannot open camera index 57"),
    ("uvc://cam", "is not a camera index"),
    ("uvc://-1", "index -1 is negative"),
    ("uvc://0?zoom=2", "unknown option 'zoom'"),
    ("uvc://0?fps=fast", "fps='fast' is not a number"),
    ("uvc://file/nonexistent/x.avi", "cannot open '/nonexistent/x.avi'"),
    ("uvc://file/", "names no file"),
])
def test_bad_urls_are_one_clear_line(url, needle):
    with pytest.raises(CameraError) as exc:
        open_camera(url)
    assert needle in str(exc.value) and "\n" not in str(exc.value)


def test_url_forms():
    assert parse_uvc_url("uvc://2?width=1280&height=720&fps=60") == (2, {"width": 1280, "height": 720, "fps": 60.0})
    assert parse_uvc_url("uvc:///dev/video3") == ("/dev/video3", {})
    assert parse_uvc_url("uvc://file/tmp/a b.avi") == ("/tmp/a b.avi", {})


def test_exposure_units_per_backend():
    assert exposure_value("V4L2", 500) == 5.0  # exposure_time_absolute counts 100 µs
    assert exposure_value("MSMF", 1e6 / 128) == -7.0  # log2 seconds: 1/128 s
    assert exposure_value("DSHOW", 1e6 / 128) == -7.0
    assert exposure_value("FFMPEG", 500) == 500.0


class V4l2Capture:
    """cv2.VideoCapture as OpenCV's V4L2 backend sets a control (cap_v4l.cpp, setProperty):
    the value rounded to an integer (cvRound), then the driver takes it or refuses it. This
    camera's V4L2_CID_EXPOSURE_AUTO menu has auto (0) and aperture priority (3) only, as many
    UVC webcams' do, so manual (1) is refused."""

    def __init__(self, backend="V4L2", auto_menu=(0, 3)):
        self.backend, self.auto_menu = backend, auto_menu
        self.controls = {cv2.CAP_PROP_AUTO_EXPOSURE: 3, cv2.CAP_PROP_EXPOSURE: 156}

    def getBackendName(self):
        return self.backend

    def get(self, prop):
        return {cv2.CAP_PROP_FRAME_WIDTH: 640, cv2.CAP_PROP_FRAME_HEIGHT: 480}.get(prop, self.controls.get(prop, -1))

    def set(self, prop, value):
        value = round(value)  # cvRound
        if prop == cv2.CAP_PROP_AUTO_EXPOSURE and value not in self.auto_menu:
            return False
        self.controls[prop] = value
        return True

    def release(self):
        pass


def test_manual_exposure_never_turns_v4l2_auto_exposure_on(caplog):
    from host_sdk.cameras.uvc import UvcCamera, manual_exposure_values

    cap = V4l2Capture()
    cam = UvcCamera("uvc://0", cap, "webcam", clock="buffer")
    with caplog.at_level(logging.WARNING, logger="host_sdk.cameras.uvc"):
        cam.configure(exposure_us=500)
    assert cap.controls[cv2.CAP_PROP_AUTO_EXPOSURE] != 0  # 0 = V4L2_EXPOSURE_AUTO, the opposite of the intent
    assert any("did not take manual exposure 500" in r.getMessage() for r in caplog.records)
    cap = V4l2Capture(auto_menu=(1, 3))  # a camera that has manual exposure takes it
    UvcCamera("uvc://0", cap, "webcam", clock="buffer").configure(exposure_us=500)
    assert cap.controls == {cv2.CAP_PROP_AUTO_EXPOSURE: 1, cv2.CAP_PROP_EXPOSURE: 5}
    assert manual_exposure_values("DSHOW") == (1.0, 0.25)  # where 0.25 means manual, it stays
