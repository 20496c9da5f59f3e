"""The root of every mocap-rig error, at the bottom of the package graph.

``MocapRigError`` is what a caller catches to tell "the rig, a file or an option was wrong"
(a message for the user) from a bug. Each layer derives its own errors from it (board,
camera, sync, capture, geometry, io, ...), some also from ``ValueError`` or ``OSError``
where that helps callers. Plain class only: this module runs on MicroPython too.
"""


class MocapRigError(Exception):
    """Something the user can fix: the message says what was wrong, the value, and what to do."""
