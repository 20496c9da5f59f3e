"""3D reconstruction: correspondence, many-point triangulation, 3D tracks, labels, gap filling.

Every stage is a function or a small class over numpy arrays; ``Reconstructor`` chains them
per frameset (live, inside ``host_sdk.capture.Capture``) and ``process_take`` runs them over a
recorded take. What comes out is ``host_sdk.markers.Markers3D``.
"""

from .errors import ReconError
from .triangulation import CameraPack, Points3D, triangulate_many

__all__ = ["CameraPack", "Points3D", "ReconError", "triangulate_many"]
