"""sim://NAME: a mock camera of a running simulated rig (hw_mocks)."""

from __future__ import annotations

import importlib
from urllib.parse import urlsplit

from .base import Camera, CameraError


def open_sim(url: str, rig=None, **kw) -> Camera:
    """The mock camera NAME of rig (a hw_mocks SimRig; default: the one running rig)."""
    name = urlsplit(url).netloc or urlsplit(url).path.lstrip("/")
    if not name:
        raise CameraError(f"{url!r} names no camera; use sim://NAME, e.g. sim://cam0")
    # The SDK reaches hw_mocks only through this URL (DESIGN.md).
    rigs = importlib.import_module("hw_mocks.rig")
    rig = rig or rigs.current_rig()
    if rig is None:
        raise CameraError(f"{url}: no simulated rig is running in this process, and a rig file cannot start one; "
                          "for the simulated rig give --rig sim (or sim:cameras=N,rate=HZ) instead of a rig file")
    return rig.camera(name)
