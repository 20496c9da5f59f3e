"""Capture: one grab thread per camera, framesets assembled by strobe, written to a take."""

from .framesets import CameraCounts, Emitted, FrameSetAssembler
from .grabber import Detector, Grabbed, Grabber
from .loop import Capture, CaptureError, strobe_count

__all__ = ["Capture", "CaptureError", "CameraCounts", "Detector", "Emitted", "FrameSetAssembler", "Grabbed",
           "Grabber", "strobe_count"]
