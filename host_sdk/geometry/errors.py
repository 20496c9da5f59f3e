"""The geometry layer's exceptions."""


class GeometryError(ValueError):
    """Input a geometry function cannot work with (shape, units, degenerate configuration)."""


class CalibrationError(GeometryError):
    """A calibration that cannot be computed or fails its quality gates; the message says what to do."""
