"""The animation layer's exception."""

from firmware_proto.errors import MocapRigError


class AnimationError(MocapRigError, ValueError):
    """A skeleton, marker set, motion or edit this layer cannot use; the message says what to change."""
