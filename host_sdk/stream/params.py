"""The XML the QTM RT protocol's ``GetParameters`` answers with (version 1.25 element names).

    xml = parameters_xml(["3d"], RigParameters(labels=[...], rate_hz=120, cameras=["cam0", ...]))

Root ``QTM_Parameters_Ver_1.25``; ``General`` (frequency, capture time, the cameras),
``The_3D`` (axis upwards, calibration time, the labels) and ``Skeletons`` (host_sdk.stream.skeleton;
``Skeleton:global`` gives the rest pose in the world). Only what the rig knows is filled in.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from typing import Sequence

from .errors import StreamError
from .skeleton import SkeletonDef, skeletons_xml

__all__ = ["RigParameters", "parameters_xml", "PARAMETER_GROUPS", "PROTOCOL_VERSION"]

PROTOCOL_VERSION = "1.25"
# The groups GetParameters answers; any other named by the protocol gets an Error packet.
PARAMETER_GROUPS = ("all", "general", "3d", "skeleton", "skeleton:global")


@dataclass
class RigParameters:
    """labels: the labelled markers, in the order of the 3D component. rate_hz: the strobe rate.
    capture_s: the take's planned length (None: until stopped). cameras: camera names.
    calibration_time: when the calibration was made (ISO text) or ''. skeletons: the skeletons
    streamed (none: GetParameters Skeleton lists none)."""

    labels: Sequence[str]
    rate_hz: float
    capture_s: float | None = None
    cameras: Sequence[str] = field(default_factory=list)
    calibration_time: str = ""
    skeletons: Sequence[SkeletonDef] = ()


def _text(parent: ET.Element, tag: str, value) -> ET.Element:
    el = ET.SubElement(parent, tag)
    el.text = str(value)
    return el


def _general(root: ET.Element, p: RigParameters) -> None:
    g = ET.SubElement(root, "General")
    _text(g, "Frequency", f"{p.rate_hz:g}")
    _text(g, "Capture_Time", f"{p.capture_s:g}" if p.capture_s is not None else "0")
    _text(g, "Start_On_External_Trigger", "False")
    for i, name in enumerate(p.cameras, start=1):
        cam = ET.SubElement(g, "Camera")
        _text(cam, "ID", i)
        _text(cam, "Model", "mocap-rig")
        _text(cam, "Serial", name)
        _text(cam, "Mode", "Marker")


def _the_3d(root: ET.Element, p: RigParameters) -> None:
    d = ET.SubElement(root, "The_3D")
    _text(d, "AxisUpwards", "+Z")  # the world frame of `calibrate ground`: Z up
    _text(d, "CalibrationTime", p.calibration_time)
    _text(d, "Labels", len(p.labels))
    for name in p.labels:
        lab = ET.SubElement(d, "Label")
        _text(lab, "Name", name)
        _text(lab, "RGBColor", 0xFFFFFF)
        _text(lab, "Trajectory_Type", "Measured")
    ET.SubElement(d, "Bones")


def parameters_xml(groups: Sequence[str], p: RigParameters) -> str:
    """GetParameters' argument words (case-insensitive) -> the XML document; StreamError naming
    a group this server does not have."""
    want = [g.lower() for g in groups] or ["all"]
    bad = [g for g in want if g not in PARAMETER_GROUPS]
    if bad:
        raise StreamError(f"GetParameters {' '.join(bad)}: not available from this rig; it has "
                          f"{', '.join(g for g in PARAMETER_GROUPS)}")
    root = ET.Element(f"QTM_Parameters_Ver_{PROTOCOL_VERSION}")
    if "all" in want or "general" in want:
        _general(root, p)
    if "all" in want or "3d" in want:
        _the_3d(root, p)
    if "all" in want or "skeleton" in want or "skeleton:global" in want:
        skeletons_xml(root, list(p.skeletons), global_="skeleton:global" in want)
    return '<?xml version="1.0" encoding="utf-8"?>\n' + ET.tostring(root, encoding="unicode")
