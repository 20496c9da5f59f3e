"""The reconstruction layer's exception."""


class ReconError(ValueError):
    """Input reconstruction cannot work with (cameras that do not match, no detections, a marker
    set naming no marker seen); the message says what was wrong and what to do."""
