"""The reconstruction layer's exception."""

from host_sdk.errors import MocapRigError


class ReconError(MocapRigError, ValueError):
    """Input reconstruction cannot work with (cameras that do not match, no detections, a marker
    set naming no marker seen); the message says what was wrong and what to do."""
