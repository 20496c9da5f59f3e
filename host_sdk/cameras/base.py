"""The one small camera interface, and opening cameras by URL.

    uvc://INDEX     a UVC camera through OpenCV: free-running, host timestamps only
    oak://MXID      a Luxonis OAK camera through depthai, externally triggered (FSIN)
    sim://NAME      a mock camera on the simulated rig (its plugin)

Schemes are plugins (host_sdk.plugins, entry point group ``mocap_rig.cameras``), built in or not.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Protocol
from urllib.parse import urlsplit

from firmware_proto.errors import MocapRigError
from host_sdk.plugins import CAMERAS
from sync.types import Frame


class CameraError(MocapRigError):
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
    # True when frames may reach the host later than real time (a simulated scene rendered on
    # the host): a capture then waits for them (its deadline grows with the take) rather than
    # calling them missing.
    lags_real_time: bool = False
    # The id (BoardInfo.board_id) of the trigger board whose strobe line exposes this camera, when
    # the camera knows it (a simulated rig's cameras do): a capture with another board refuses
    # to start, as every frameset would come out with the camera missing.
    board_id: str = ""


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


def register_scheme(scheme: str, factory: Callable[..., Camera]) -> None:
    """Add a camera kind for this process: ``factory(url, **kw) -> Camera``.

    A package adds one for good through the ``mocap_rig.cameras`` entry point group
    (host_sdk.plugins); its module loads only when a URL of its scheme is opened, so that
    opening one kind never imports another kind's heavy library.
    """
    CAMERAS.register(scheme, factory)


def open_camera(url: str, **kw) -> Camera:
    """URL -> an open Camera, by the factory its scheme names (CameraError listing the installed schemes)."""
    scheme = urlsplit(url).scheme
    factory = CAMERAS.get(scheme) if scheme and url.startswith(scheme + "://") else None
    if factory is None:
        installed = ", ".join(f"{s}://" for s in CAMERAS.names()) or "none"
        raise CameraError(f"unknown camera URL {url!r}; installed camera schemes: {installed}")
    return factory(url, **kw)
