"""depthai v3 messages -> the SDK's types, and the camera controls we send. No device needed.

Pure functions over depthai's own classes (ImgFrame, CameraControl, MessageQueue), so the OAK
backend's data path is tested with the real types on a host without a camera.
"""

from __future__ import annotations

import datetime

import depthai as dai
import numpy as np

from sync.types import Frame

from .base import CameraDisconnected, CameraError

_T = dai.ImgFrame.Type
# Formats whose first plane is 8-bit luma, one byte per pixel, `stride` bytes a row.
LUMA_FIRST = frozenset({_T.GRAY8, _T.RAW8, _T.YUV400p, _T.NV12, _T.NV21, _T.YUV420p, _T.YUV422p, _T.YUV444p})
_US = datetime.timedelta(microseconds=1)


def image_of(msg: dai.ImgFrame) -> np.ndarray:
    """An ImgFrame's luma -> (H, W) uint8, a copy that outlives the message.

    GRAY8, RAW8 and the planar/semi-planar YUV formats (NV12, ...) carry luma in their
    first plane; rows are `getStride()` bytes apart, which may exceed the width.
    """
    kind = msg.getType()
    if kind not in LUMA_FIRST:
        raise CameraError(f"OAK frame type {kind.name} is not 8-bit luma; request GRAY8 output from the camera")
    w, h, stride = msg.getWidth(), msg.getHeight(), msg.getStride()
    data = np.asarray(msg.getData(), dtype=np.uint8).ravel()
    if w <= 0 or h <= 0 or stride < w or data.size < stride * (h - 1) + w:
        raise CameraError(f"OAK frame {w}x{h} (stride {stride}) holds only {data.size} bytes; the message is corrupt")
    rows = np.lib.stride_tricks.as_strided(data, shape=(h, w), strides=(stride, 1))
    return rows.copy()


def device_us(msg: dai.ImgFrame) -> int:
    """Exposure start on the device's monotonic clock, integer µs.

    depthai stamps the end of exposure; START subtracts the frame's exposure time.
    Integer timedelta division: no float rounding after days of uptime.
    """
    return msg.getTimestampDevice(dai.CameraExposureOffset.START) // _US


def host_ns(msg: dai.ImgFrame) -> int:
    """Exposure start on the host's monotonic clock (time.monotonic_ns), integer ns.

    depthai maps the device clock to the host's steady clock by its own time sync with the
    device (ImgFrame::getTimestamp), and std::chrono::steady_clock is the clock
    time.monotonic_ns reads. A stamp taken on the host when the frame is handed to Python
    would add the wait for the GIL on depthai's reader thread to every frame.
    """
    return msg.getTimestamp(dai.CameraExposureOffset.START) // _US * 1000


def to_frame(msg: dai.ImgFrame, camera: str, keep_image: bool = True) -> Frame:
    """ImgFrame -> sync.types.Frame (seq = the device's own frame counter; t_host_ns = the exposure
    start on the host clock, by depthai's time sync)."""
    return Frame(camera, int(msg.getSequenceNum()), device_us(msg), host_ns(msg),
                 image_of(msg) if keep_image else None)


def read_frame(queue: dai.MessageQueue, timeout: float, camera: str, url: str) -> Frame | None:
    """The next frame from a depthai queue, None after timeout s; CameraDisconnected once closed."""
    try:
        msg = queue.tryGet() if timeout <= 0 else queue.get(datetime.timedelta(seconds=timeout))
    except dai.MessageQueue.QueueException:
        raise CameraDisconnected(f"{url}: the device's frame queue closed (unplugged or crashed)") from None
    except RuntimeError as exc:  # XLink errors surface as RuntimeError
        raise CameraDisconnected(f"{url}: device link failed ({str(exc).splitlines()[0]})") from None
    if msg is None:
        return None
    if not isinstance(msg, dai.ImgFrame):
        raise CameraError(f"{url}: expected ImgFrame from the camera queue, got {type(msg).__name__}")
    return to_frame(msg, camera)


def iso_of(gain: float) -> int:
    """Linear analog gain (1 = unity) -> depthai's sensitivity ISO (100 per unit gain, 100..1600)."""
    if not 1.0 <= gain <= 16.0:
        raise CameraError(f"gain {gain} is outside 1..16 (ISO 100..1600 on OAK sensors)")
    return round(100 * gain)


def apply_controls(ctrl: dai.CameraControl, *, exposure_us: float | None, iso: int | None,
                   trigger: str) -> dai.CameraControl:
    """Fill a CameraControl (a node's initialControl, or one sent while running).

    trigger: 'snapshot'  setExternalTrigger(1, 0): one frame per rising FSIN edge, at any time
                         (global-shutter OV9282/OV9782/AR0234);
             'fsync'     FrameSyncMode.INPUT: continuous streaming locked to FSIN, which must
                         come at the configured sensor fps (also rolling-shutter IMX sensors);
             'off'       free-running.
    Manual exposure keeps every camera of the rig at the same exposure: AE would differ per camera.
    """
    if exposure_us is not None:
        ctrl.setManualExposure(int(round(exposure_us)), int(iso if iso is not None else 100))
    if trigger == "snapshot":
        ctrl.setExternalTrigger(1, 0)
    elif trigger == "fsync":
        ctrl.setFrameSyncMode(dai.CameraControl.FrameSyncMode.INPUT)
    elif trigger == "off":
        ctrl.setFrameSyncMode(dai.CameraControl.FrameSyncMode.OFF)
    else:
        raise CameraError(f"unknown OAK trigger mode {trigger!r}; use snapshot, fsync or off")
    return ctrl
