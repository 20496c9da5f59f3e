"""Types that cross package lines (see DESIGN.md). Plain and serialisable: no host state."""

from __future__ import annotations

from typing import Any, NamedTuple


class Strobe(NamedTuple):
    """One trigger edge as the board reported it.

    seq: strobe number in its run (0 at START), extended past the board's u32 wrap.
    t_board_us: board time of the edge, 64-bit µs since the board's epoch.
    """

    seq: int
    t_board_us: int


class Frame(NamedTuple):
    """One image as a camera delivered it, before association with a strobe.

    seq: the camera's own frame counter (as the device reports it).
    t_device_us: the device's timestamp of the exposure in µs on the device's clock, raw
        (it may wrap; sync.clock unwraps it).
    t_host_ns: host time.monotonic_ns() when the frame reached the host.
    image: (H, W) uint8, or None when only metadata is kept.
    """

    camera: str
    seq: int
    t_device_us: int
    t_host_ns: int
    image: Any = None


class Detections(NamedTuple):
    """Marker centroids found in one frame (host_sdk.vision), in the frame's pixel coordinates.

    xy: (N, 2) float64 sub-pixel centroids, pixel (0, 0) the centre of the top-left pixel.
    size: (N,) blob area in pixels. peak: (N,) peak value above background (DN).
    roundness: (N,) minor/major axis ratio of the blob's second moments, 1 for a round spot.
    flags: (N,) uint8 bit flags (host_sdk.vision.blobs: MERGED, ...).
    """

    camera: str
    seq: int
    xy: Any
    size: Any
    peak: Any
    roundness: Any
    flags: Any


class FrameSet(NamedTuple):
    """Everything the rig saw at one strobe: what the capture loop hands on.

    frames: camera name -> Frame (image or not) for the cameras that delivered this strobe.
    detections: camera name -> Detections, where detection ran.
    missing: names of the rig's cameras with no frame for this strobe (dropped, unplugged, late).
    """

    strobe: Strobe
    frames: dict
    detections: dict
    missing: tuple
