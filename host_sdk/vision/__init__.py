"""Marker detection: full-frame blobs, window search around predictions, per-camera detector.

    from host_sdk.vision import detect_blobs, detect_in_windows, CameraDetector, RigDetector, BlobParams
"""

from .blobs import detect_blobs, estimate_background, find_candidates
from .params import (CUT, EDGE, MERGED, NOT_ROUND, REJECTED, SATURATED, SMEAR, TOO_LARGE, TOO_SMALL,
                     BlobParams, VisionError, flag_names)
from .windows import detect_in_windows
from .detector import CameraDetector, RigDetector

__all__ = ["CameraDetector", "RigDetector", "detect_blobs", "estimate_background", "find_candidates", "detect_in_windows", "BlobParams",
           "VisionError", "flag_names", "MERGED", "SATURATED", "EDGE", "CUT", "TOO_SMALL", "TOO_LARGE",
           "NOT_ROUND", "SMEAR", "REJECTED"]
