"""The animation layer's exception."""


class AnimationError(ValueError):
    """A skeleton, marker set, motion or edit this layer cannot use; the message says what to change."""
