"""The geometry layer's exceptions."""

from firmware_proto.errors import MocapRigError


class GeometryError(MocapRigError, ValueError):
    """Input a geometry function cannot work with (shape, units, degenerate configuration)."""


class CalibrationError(GeometryError):
    """A calibration that cannot be computed or fails its quality gates; the message says what to do."""
