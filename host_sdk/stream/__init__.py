"""The live stream: labelled 3D markers and skeletons per frameset in the QTM RT protocol (version 1.25).

    from host_sdk.stream import RTServer, RigParameters, frame_from_markers

    with RTServer(RigParameters(labels, rate_hz=120), "127.0.0.1", 22223) as server:
        server.publish(frame_from_markers(fs.markers, labels, t_us))

``packets`` encodes the protocol's packets, ``params`` the GetParameters XML, ``skeleton`` the
Skeleton component and parameters, ``rates`` the 2D drop and out-of-sync rates, ``server`` serves
the clients, ``live`` solves the skeleton beside a capture (``mocap-rig live`` is the command
that runs them all).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from host_sdk.markers import Markers3D

from .errors import StreamError
from .packets import Component, StreamFrame
from .params import PROTOCOL_VERSION, RigParameters
from .rates import FrameRates
from .server import DEFAULT_PORT, RTServer, parse_address
from .skeleton import SegmentPoses, SkeletonDef

__all__ = ["RTServer", "RigParameters", "StreamFrame", "StreamError", "Component", "frame_from_markers",
           "parse_address", "DEFAULT_PORT", "PROTOCOL_VERSION", "FrameRates", "SegmentPoses", "SkeletonDef"]


def frame_from_markers(markers: Markers3D, labels: Sequence[str], t_us: int, row: int = 0) -> StreamFrame:
    """Row `row` of a Markers3D -> StreamFrame: the columns named in labels in that order (NaN for a
    label the row lacks), and every column named ``*ID`` (an unlabelled track) as a free marker."""
    index = {lab: k for k, lab in enumerate(markers.labels)}
    cols = np.array([index.get(lab, -1) for lab in labels], dtype=np.int64)
    have = cols >= 0
    xyz = np.full((len(labels), 3), np.nan)
    res = np.full(len(labels), np.nan)
    xyz[have] = markers.xyz[row, cols[have]]
    res[have] = markers.residual[row, cols[have]]
    free = [k for k, lab in enumerate(markers.labels) if lab.startswith("*") and lab[1:].isdigit()]
    free = [k for k in free if np.all(np.isfinite(markers.xyz[row, k]))]
    return StreamFrame(markers.first_frame + row, int(t_us), xyz, res,
                       markers.xyz[row, free].reshape(-1, 3), np.array([int(markers.labels[k][1:]) for k in free],
                                                                       dtype=np.uint32),
                       markers.residual[row, free])
