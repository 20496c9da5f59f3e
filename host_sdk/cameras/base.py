"""The one small camera interface, and opening cameras by URL.

    sim://NAME      a mock camera on the simulated rig (hw_mocks)
    uvc://INDEX     a UVC camera through OpenCV: free-running, host timestamps only
    oak://MXID      a Luxonis OAK camera through depthai, externally triggered (FSIN)
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Callable, Protocol
from urllib.parse import urlsplit

from sync.types import Frame


class CameraError(Exception):
    """Anything that went wrong with a camera."""


class CameraDisconnected(CameraError):
    """The camera went away (unplugged, crashed, closed)."""


class CameraTimeout(CameraError):
    """No frame arrived in time."""


@dataclass(frozen=True)
class CameraInfo:
    name: str
    url: str
    width: int
    height: int
    # True when exposures follow the trigger board's strobe; False for free-running
    # cameras, which sync-test reports as software-synced only.
    hardware_sync: bool
    model: str = ""


class Camera(Protocol):
    info: CameraInfo

    def configure(self, *, exposure_us: float | None = None, gain: float | None = None,
                  external_trigger: bool = True) -> None:
        """Set manual exposure (µs) and gain, and trigger mode. Equal exposure on every camera of a rig.

        gain: linear analog gain, 1 = unity (OAK: ISO 100 per unit; UVC: the driver's own unit).
        external_trigger: expose on the board's strobe; free-running cameras log and ignore it.
        """

    def start(self) -> None:
        """Begin delivering frames."""

    def stop(self) -> None:
        """Stop delivering frames; frames already delivered stay readable."""

    def read(self, timeout: float) -> Frame | None:
        """The next frame, or None after timeout s; raises CameraDisconnected when gone."""

    def close(self) -> None:
        """Release the device; idempotent."""


SCHEMES: dict[str, str | Callable[..., Camera]] = {
    # Lazy, so that opening one kind never imports another kind's heavy library.
    "sim": "host_sdk.cameras.sim:open_sim",
    "uvc": "host_sdk.cameras.uvc:open_uvc",
    "oak": "host_sdk.cameras.oak:open_oak",
}


def register_scheme(scheme: str, factory: Callable[..., Camera] | str) -> None:
    """Add a camera kind: factory(url, **kw) -> Camera, or "module:function"."""
    SCHEMES[scheme] = factory


def open_camera(url: str, **kw) -> Camera:
    """URL -> an open Camera."""
    scheme = urlsplit(url).scheme
    factory = SCHEMES.get(scheme)
    if factory is None:
        raise CameraError(f"unknown camera URL {url!r}; use sim://NAME, uvc://INDEX or oak://MXID")
    if isinstance(factory, str):
        mod, _, fn = factory.partition(":")
        factory = getattr(importlib.import_module(mod), fn)
    return factory(url, **kw)
