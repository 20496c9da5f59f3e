"""Finding cameras on this host: UVC devices that OpenCV opens, and OAK devices depthai reaches."""

from __future__ import annotations

import glob
import logging
import re
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FoundCamera:
    url: str
    kind: str  # "uvc" or "oak"
    description: str
    hardware_sync: bool  # exposes on the board's strobe (OAK, FSIN) or free-runs (UVC)

    def as_dict(self) -> dict:
        return asdict(self)


def uvc_candidates(max_index: int = 8) -> list[int]:
    """Indices worth probing: /dev/videoN on Linux (metadata nodes fail the probe), else 0..max_index-1."""
    if sys.platform.startswith("linux"):
        nums = (re.fullmatch(r"/dev/video(\d+)", p) for p in glob.glob("/dev/video*"))
        return sorted(int(m.group(1)) for m in nums if m)
    return list(range(max_index))


def _v4l2_name(index: int) -> str:
    try:
        return Path(f"/sys/class/video4linux/video{index}/name").read_text().strip()
    except OSError:
        return ""


def find_uvc_cameras(indices: list[int] | None = None) -> list[FoundCamera]:
    """UVC cameras whose index opens in cv2.VideoCapture and delivers a frame size."""
    import cv2

    from .uvc import camera_api, quiet_opencv

    found = []
    for i in uvc_candidates() if indices is None else indices:
        with quiet_opencv():
            cap = cv2.VideoCapture(i, camera_api())
            try:
                if not cap.isOpened():
                    continue
                w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
                backend = cap.getBackendName()
            finally:
                cap.release()
        name = _v4l2_name(i) or "UVC camera"
        found.append(FoundCamera(f"uvc://{i}", "uvc", f"{name} {w}x{h} via {backend}, free-running", False))
    return found


def find_oak_cameras() -> list[FoundCamera]:
    """OAK devices depthai can reach (a short search: a host without any answers in ~0.5 s)."""
    from .oak import find_oak_devices

    return [FoundCamera(f"oak://{dev_id}", "oak", desc, True) for dev_id, desc in find_oak_devices()]


def find_cameras() -> list[FoundCamera]:
    """Every camera this host can see: UVC first, then OAK."""
    return find_uvc_cameras() + find_oak_cameras()
