"""3D reconstruction: correspondence, many-point triangulation, 3D tracks, labels, gap filling.

Every stage is a function or a small class over numpy arrays; ``Reconstructor`` chains them
per frameset (live: ``Capture(..., reconstructor=Reconstructor(cal, "plug-in-gait-39"))`` puts
each frameset's Markers3D on ``fs.markers``) and ``process_take`` runs them over a recorded
take. What comes out is ``host_sdk.markers.Markers3D``.
"""

from .correspondence import CorrespondParams, FramePoints, correspond
from .errors import ReconError
from .gapfill import GapReport, fill_gaps, smooth
from .labels import Labeller, fit_markerset
from .markerset import MarkerSet, load_markerset
from .offline import ProcessSummary, load_markers_npz, process_take, save_markers_npz
from .reconstruct import FrameResult, Reconstructor
from .tracks3d import Track3DParams, Tracker3D
from .triangulation import CameraPack, Points3D, triangulate_many

__all__ = ["CameraPack", "CorrespondParams", "FramePoints", "FrameResult", "GapReport", "Labeller", "MarkerSet",
           "Points3D", "ProcessSummary", "ReconError", "Reconstructor", "Track3DParams", "Tracker3D", "correspond",
           "fill_gaps", "fit_markerset", "load_markers_npz", "load_markerset", "process_take", "save_markers_npz",
           "smooth", "triangulate_many"]
