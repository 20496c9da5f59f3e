"""The sync layer's exception."""

from firmware_proto.errors import MocapRigError


class SyncError(MocapRigError, ValueError):
    """Bad or insufficient timing data for a clock model or an association.

    The message says what was wrong, the value, and what to do, in one line.
    """
