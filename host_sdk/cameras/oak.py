"""oak://MXID: a Luxonis OAK camera through depthai v3, exposing on the trigger board's strobe (FSIN).

    oak://14442C10D13EABCE00
    oak://14442C10D13EABCE00?socket=CAM_B&size=1280x800&trigger=snapshot
    oak://...?trigger=fsync&fps=120     rolling-shutter sensors: FSIN at the sensor's fps

depthai is optional (the ``oak`` extra): this module imports it only when a camera opens,
so ``import host_sdk.cameras`` and every other scheme work without it.
"""

from __future__ import annotations

import importlib
import logging
import os
from dataclasses import dataclass
from urllib.parse import parse_qs, urlsplit

from .base import CameraError

log = logging.getLogger(__name__)

TRIGGERS = ("snapshot", "fsync", "off")


@dataclass
class OakSettings:
    """What the device pipeline is built from; configure() changes exposure, gain and trigger."""

    socket: str = "CAM_A"
    size: tuple[int, int] = (1280, 800)
    fps: float | None = None  # sensor fps; 'fsync' needs the strobe rate, 'snapshot' only a ceiling
    trigger: str = "snapshot"
    exposure_us: float | None = None
    gain: float = 1.0
    queue_size: int = 8


def _size(text: str) -> tuple[int, int]:
    w, x, h = text.lower().partition("x")
    if not x:
        raise ValueError(text)
    return int(w), int(h)


_QUERY = {"socket": str, "size": _size, "fps": float, "trigger": str, "queue": int}


def parse_oak_url(url: str) -> tuple[str, OakSettings]:
    """'oak://MXID?socket=CAM_B&size=640x400' -> ('MXID', OakSettings(...)); CameraError naming what is wrong."""
    parts = urlsplit(url)
    device_id = parts.netloc or parts.path.strip("/")
    if not device_id:
        raise CameraError(f"{url!r} names no device; use oak://MXID (see 'mocap-rig devices')")
    s = OakSettings()
    for key, values in parse_qs(parts.query).items():
        if key not in _QUERY:
            raise CameraError(f"{url}: unknown option {key!r}; oak:// takes {', '.join(_QUERY)}")
        try:
            value = _QUERY[key](values[-1])
        except ValueError:
            raise CameraError(f"{url}: {key}={values[-1]!r} is malformed (size=WxH, fps and queue numbers)") from None
        setattr(s, "queue_size" if key == "queue" else key, value)
    if s.trigger not in TRIGGERS:
        raise CameraError(f"{url}: trigger={s.trigger!r}; use {', '.join(TRIGGERS)}")
    if s.trigger == "fsync" and s.fps is None:
        raise CameraError(f"{url}: trigger=fsync streams at the sensor's fps; give fps= equal to the strobe rate")
    if min(s.size) <= 0 or s.queue_size < 1:
        raise CameraError(f"{url}: size {s.size} and queue {s.queue_size} must be positive")
    return device_id, s


def require_depthai():
    """The depthai module, or a one-line CameraError saying how to install it.

    No DEPTHAI_SEARCH_TIMEOUT here: depthai reads it only for a blocking search
    (getAnyAvailableDevice, or a Device built from a DeviceInfo with no state or protocol);
    getAllAvailableDevices, which we call, scans once, and the DeviceInfo it returns opens
    without a search (depthai-core src/device/DeviceBase.cpp).
    """
    # depthai logs to stdout, where it would corrupt --json output; DEPTHAI_LEVEL=warn shows more.
    os.environ.setdefault("DEPTHAI_LEVEL", "error")
    try:
        return importlib.import_module("depthai")
    except ImportError:
        raise CameraError("oak:// cameras need depthai: pip install 'mocap-rig[oak]'") from None


def open_oak(url: str, *, name: str | None = None, connect=None):
    """oak://MXID -> an open OakCamera (the device booted, the pipeline built on start()).

    Cameras on several sockets of one device share it (oak_device.OakDevice). connect(settings)
    -> OakStream replaces the device (tests drive the backend through real depthai queues with it).
    """
    device_id, settings = parse_oak_url(url)
    require_depthai()
    from .oak_camera import OakCamera
    from .oak_device import OakDevice, OakSocket

    if connect is None:
        connect = OakSocket(OakDevice.acquire(url, device_id))
    return OakCamera(url, name or f"oak-{device_id}", settings, connect)


def find_oak_devices() -> list[tuple[str, str]]:
    """(device id, description) of each OAK this host can reach; [] without depthai."""
    try:
        dai = require_depthai()
    except CameraError as exc:
        log.info("%s; OAK cameras are not listed", exc)
        return []
    found = []
    for info in dai.Device.getAllAvailableDevices():
        desc = f"{info.platform.name} over {info.protocol.name} ({info.state.name})"
        found.append((info.getDeviceId(), desc))
    return found
