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

    :seq: the camera's own frame counter (as the device reports it).
    :t_device_us: the device's timestamp of the exposure in µs on the device's clock, raw
        (it may wrap; sync.clock unwraps it).
    :t_host_ns: host time.monotonic_ns() when the frame reached the host.
    :image: (H, W) uint8, or None when only metadata is kept.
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


# Why a camera has no frame in a frameset (FrameSet.missing; a take stores the code beside it).
MISSING_DROPPED = 1      # the device (or the link) lost it: the associator saw no frame
MISSING_HOST_BUFFER = 2  # it reached the host, but the grab ring was full and it was shed
MISSING_DISCONNECTED = 3  # the camera had gone away
MISSING_TIMEOUT = 4      # nothing decided by the frameset's deadline (may arrive later: late)
MISSING_UNSYNCED = 5     # the camera does not follow the strobes (free-running, other rate)
MISSING_NAMES = {MISSING_DROPPED: "dropped", MISSING_HOST_BUFFER: "host_buffer",
                 MISSING_DISCONNECTED: "disconnected", MISSING_TIMEOUT: "timeout", MISSING_UNSYNCED: "unsynced"}

# Why a frame is in no frameset (an extra frame).
EXTRA_LATE = 1        # decided after its frameset had gone out
EXTRA_DUPLICATE = 2   # a second frame for a strobe that already has one
EXTRA_UNEXPECTED = 3  # matches no strobe
EXTRA_NAMES = {EXTRA_LATE: "late", EXTRA_DUPLICATE: "duplicate", EXTRA_UNEXPECTED: "unexpected"}


class FrameSet(NamedTuple):
    """Everything the rig saw at one strobe: what the capture loop hands on.

    :frames: camera name -> Frame (image or not) for the cameras that delivered this strobe.
    :detections: camera name -> Detections, where detection ran.
    :missing: names of the rig's cameras with no frame for this strobe (dropped, unplugged, late);
        why each one is missing is a MISSING_* code, which the capture hands on beside it.
    :markers: the frameset's labelled 3D markers (a one-frame host_sdk.markers.Markers3D) when the
        capture runs a reconstructor, else None.
    """

    strobe: Strobe
    frames: dict
    detections: dict
    missing: tuple
    markers: Any = None
