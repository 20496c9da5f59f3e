"""The SDK's error root and the error for a bad argument.

Every mocap-rig error derives from ``MocapRigError`` (defined at the bottom of the package
graph, in ``firmware_proto.errors``, and re-exported here for integrators)::

    try:
        ...
    except MocapRigError as exc:     # the rig, a file or an option was wrong: tell the user
        print(exc)

Anything else that escapes is a bug, and the CLI shows its traceback.
"""

from __future__ import annotations

from firmware_proto.errors import MocapRigError

__all__ = ["MocapRigError", "UsageError"]


class UsageError(MocapRigError, ValueError):
    """An option or argument out of range, or a path that cannot be used; the message names it."""
