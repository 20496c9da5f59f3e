"""The sync layer's exception."""


class SyncError(ValueError):
    """Bad or insufficient timing data for a clock model or an association.

    The message says what was wrong, the value, and what to do, in one line.
    """
