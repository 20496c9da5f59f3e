"""Geometry: camera models, calibration, triangulation. Pure functions over numpy arrays, SI units.

    from host_sdk.geometry import CameraModel, triangulate, load_calibration

    cal = load_calibration("world.toml")              # Calibration: .cameras, list of CameraModel
    X = triangulate(uv, cal.cameras).points           # (C, N, 2) pixels, NaN unseen -> (N, 3) m

Names load their module on first use (``host_sdk._exports``).
"""

from host_sdk._exports import lazy_exports

# Eager: the function shares its module's name, and the package attribute must be the function
# whichever of them is imported first.
from .triangulate import triangulate

_NAMES = {
    **dict.fromkeys(["CameraModel", "look_at_rotation"], ".camera"),
    **dict.fromkeys(["Triangulation", "normalized_observations", "ray_angles"], ".triangulate"),
    **dict.fromkeys(["Calibration", "CameraResiduals", "QualityGates", "WandStats"], ".calibration"),
    **dict.fromkeys(["GeometryError", "CalibrationError"], ".errors"),
    **dict.fromkeys(["DLTResult", "dlt_camera"], ".dlt"),
    **dict.fromkeys(["Pattern", "parse_pattern", "Corners", "find_corners", "IntrinsicsResult",
                     "calibrate_intrinsics", "calibrate_from_corners", "IntrinsicsCollector"], ".intrinsics"),
    **dict.fromkeys(["RelativePose", "relative_pose", "relative_pose_pixels"], ".essential"),
    **dict.fromkeys(["Wand", "WandCalibration", "label_wand_blobs", "calibrate_wand", "wand_stats"], ".wand"),
    **dict.fromkeys(["BundleResult", "bundle_adjust"], ".bundle"),
    **dict.fromkeys(["LFrameGeometry", "Similarity", "ground_from_blobs", "apply_similarity"], ".ground"),
    **dict.fromkeys(["blobs_from_take"], ".observations"),
    **dict.fromkeys(["plot_intrinsics_report", "plot_calibration_report"], ".report"),
    # Calibration files live in host_sdk.io (they import this package: loaded lazily, no cycle).
    **dict.fromkeys(["load_calibration", "save_calibration"], "host_sdk.io.calibfile"),
}

__getattr__, __dir__ = lazy_exports(__name__, _NAMES)

__all__ = sorted(["triangulate", *_NAMES])
