"""Take recording, rig files, calibration files and marker files (C3D, TRC, CSV, BVH).

    from host_sdk.io import TakeWriter, Take, load_calibration, read_markers, write_markers

Names load their module on first use (``host_sdk._exports``): reading a take does not load ezc3d.
"""

from host_sdk._exports import lazy_exports

_NAMES = {
    **dict.fromkeys(["Take", "TakeWriter", "TakeError"], ".take"),
    **dict.fromkeys(["RigFile", "RigFileError", "CameraEntry"], ".rigfile"),
    **dict.fromkeys(["load_calibration", "save_calibration", "CalibrationFileError"], ".calibfile"),
    **dict.fromkeys(["read_markers", "write_markers", "convert", "MarkerFileError"], ".markerfile"),
    **dict.fromkeys(["read_c3d", "write_c3d", "C3dError", "AnalogChannels"], ".c3d"),
    **dict.fromkeys(["read_trc", "write_trc", "TrcError"], ".trc"),
    **dict.fromkeys(["read_csv", "write_csv", "CsvError"], ".csv"),
    **dict.fromkeys(["Bvh", "BvhError", "read_bvh"], ".bvh"),
    **dict.fromkeys(["write_bvh"], ".bvh_write"),
    **dict.fromkeys(["parse_units", "UnitsError"], ".units"),
}

__getattr__, __dir__ = lazy_exports(__name__, _NAMES)

__all__ = sorted(_NAMES)
