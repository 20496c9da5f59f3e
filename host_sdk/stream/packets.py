"""The QTM RT protocol's packets (version 1.25, docs.qualisys.com/qtm-rt-protocol), little endian.

Every packet is a header ``size (uint32, header included), type (uint32)`` and a body. Text
bodies (Command, XML, Error) end with a NUL. A Data packet's body is ``timestamp (int64, µs),
frame number (uint32), component count (uint32)`` then each component as ``size (uint32,
these 8 bytes included), type (uint32)`` and its data. The components this server sends:

    3D           marker count (uint32), 2D drop rate (uint16), 2D out-of-sync rate (uint16),
                 then per labelled marker x, y, z (float32, mm; NaN where unseen). The rates are
                 camera frames per thousand over the last second of framesets (StreamFrame's)
    3DRes        the same with a residual (float32, mm) after each z
    3DNoLabels   the same header, then per unlabelled marker x, y, z (float32, mm), id (uint32)
    3DNoLabelsRes  x, y, z, id, residual
    Skeleton     skeleton count, then per skeleton its segments (host_sdk.stream.skeleton);
                 Skeleton:global the same in world coordinates

Pure functions over bytes and numpy arrays; the server (host_sdk.stream.server) frames them
on its sockets.
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass

import numpy as np

from .errors import StreamError
from .skeleton import SegmentPoses, SkeletonDef, skeleton_component

__all__ = ["PacketType", "Component", "COMPONENT_NAMES", "HEADER", "StreamFrame", "text_packet",
           "data_packet", "PacketReader"]

HEADER = struct.Struct("<II")
_DATA_HEAD = struct.Struct("<qII")
_COMPONENT_HEAD = struct.Struct("<II")
_3D_HEAD = struct.Struct("<IHH")
# A client's command is short text; anything this large is not the protocol.
MAX_CLIENT_PACKET = 1 << 16


class PacketType(enum.IntEnum):
    ERROR = 0
    COMMAND = 1
    XML = 2
    DATA = 3
    NO_MORE_DATA = 4
    C3D_FILE = 5
    EVENT = 6
    DISCOVER = 7
    QTM_FILE = 8


class Component(enum.IntEnum):
    """The data component types of the protocol that this server can send."""

    D3 = 1
    D3_NO_LABELS = 2
    D3_RES = 9
    D3_NO_LABELS_RES = 10
    SKELETON = 18
    # Skeleton:global is type 18 on the wire; the bit above the type byte only tells the two apart here.
    SKELETON_GLOBAL = 0x100 | 18

    @property
    def wire_type(self) -> int:
        return int(self) & 0xFF


# The names StreamFrames and GetCurrentFrame take (case-insensitive).
COMPONENT_NAMES = {"3d": Component.D3, "3dres": Component.D3_RES, "3dnolabels": Component.D3_NO_LABELS,
                   "3dnolabelsres": Component.D3_NO_LABELS_RES, "skeleton": Component.SKELETON,
                   "skeleton:global": Component.SKELETON_GLOBAL}


@dataclass(frozen=True)
class StreamFrame:
    """One frameset as the stream sends it.

    frame: the strobe number. t_us: the strobe's mid-exposure time on the host clock, µs.
    xyz: (M, 3) m of the labelled markers in the order GetParameters 3D lists them, NaN where
    unseen; residual: (M,) m or None. free_xyz: (K, 3) m unlabelled markers, free_id (K,) their
    track ids, free_residual (K,) m or None. drop_rate, out_of_sync_rate: the 3D components' 2D
    figures, camera frames per thousand (0..1000). skeletons: (definition, poses or None when not
    solved yet) per skeleton, in the order GetParameters Skeleton lists them.
    """

    frame: int
    t_us: int
    xyz: np.ndarray
    residual: np.ndarray | None = None
    free_xyz: np.ndarray | None = None
    free_id: np.ndarray | None = None
    free_residual: np.ndarray | None = None
    drop_rate: int = 0
    out_of_sync_rate: int = 0
    skeletons: tuple[tuple[SkeletonDef, SegmentPoses | None], ...] = ()


def text_packet(kind: PacketType, text: str) -> bytes:
    """A Command, XML or Error packet: the text, NUL-terminated."""
    body = text.encode("utf-8") + b"\0"
    return HEADER.pack(HEADER.size + len(body), int(kind)) + body


def _mm(a: np.ndarray | None, n: int) -> np.ndarray:
    if a is None:
        return np.full(n, np.nan, np.float32)
    return (np.asarray(a, np.float64) * 1e3).astype(np.float32)


def _component(kind: Component, frame: StreamFrame) -> bytes:
    if kind in (Component.SKELETON, Component.SKELETON_GLOBAL):
        body = skeleton_component(list(frame.skeletons), kind == Component.SKELETON_GLOBAL)
        return _COMPONENT_HEAD.pack(_COMPONENT_HEAD.size + len(body), kind.wire_type) + body
    labelled = kind in (Component.D3, Component.D3_RES)
    with_res = kind in (Component.D3_RES, Component.D3_NO_LABELS_RES)
    if labelled:
        xyz = np.asarray(frame.xyz, np.float64).reshape(-1, 3)
        res = frame.residual
    else:
        xyz = np.zeros((0, 3)) if frame.free_xyz is None else np.asarray(frame.free_xyz, np.float64).reshape(-1, 3)
        res = frame.free_residual
    n = len(xyz)
    cols = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if not labelled:
        cols.append(("id", "<u4"))
    if with_res:
        cols.append(("res", "<f4"))
    rec = np.zeros(n, dtype=cols)
    mm = (xyz * 1e3).astype(np.float32)
    rec["x"], rec["y"], rec["z"] = mm[:, 0], mm[:, 1], mm[:, 2]
    if not labelled:
        rec["id"] = np.zeros(n, np.uint32) if frame.free_id is None else np.asarray(frame.free_id, np.uint32)
    if with_res:
        rec["res"] = _mm(res, n)
    body = _3D_HEAD.pack(n, _rate(frame.drop_rate), _rate(frame.out_of_sync_rate)) + rec.tobytes()
    return _COMPONENT_HEAD.pack(_COMPONENT_HEAD.size + len(body), int(kind)) + body


def _rate(per_mille: int) -> int:
    return int(min(1000, max(0, per_mille)))


def data_packet(frame: StreamFrame, components: tuple[Component, ...]) -> bytes:
    """A Data packet of frame with the components asked for, in that order."""
    parts = b"".join(_component(c, frame) for c in components)
    body = _DATA_HEAD.pack(int(frame.t_us), int(frame.frame) & 0xFFFFFFFF, len(components)) + parts
    return HEADER.pack(HEADER.size + len(body), int(PacketType.DATA)) + body


def no_more_data_packet() -> bytes:
    return HEADER.pack(HEADER.size, int(PacketType.NO_MORE_DATA))


class PacketReader:
    """Bytes from a client in, whole packets (type, body) out; StreamError on a malformed header."""

    def __init__(self) -> None:
        self._buf = bytearray()

    def feed(self, data: bytes) -> list[tuple[int, bytes]]:
        self._buf += data
        out = []
        while len(self._buf) >= HEADER.size:
            size, kind = HEADER.unpack_from(self._buf, 0)
            if size < HEADER.size or size > MAX_CLIENT_PACKET:
                raise StreamError(f"a client sent a packet of {size} bytes (header included); a QTM RT "
                                  f"command is {HEADER.size}..{MAX_CLIENT_PACKET} bytes: is it speaking the "
                                  "QTM RT protocol, little endian?")
            if len(self._buf) < size:
                break
            out.append((kind, bytes(self._buf[HEADER.size:size])))
            del self._buf[:size]
        return out
